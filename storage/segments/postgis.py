"""PostgreSQL + PostGIS implementation of the segment store: the shared store of a scaled-out
deployment, written by every worker directly and read by the map service and QGIS.

Why these choices:
* Same records, same natural key, same ordering as the SQLite store (`busride.storage.segments.sqlite`):
  a pass is an UPSERT on (bus_id, segment_id, t_enter_ns), so re-sent and replayed passes land on the
  same row whatever the delivery guarantee upstream.
* Pass columns follow the pass model (`PASS_COLUMNS`) through one codec table: a new field of
  `PassRecord` must say how it is stored or the import fails. The tables themselves are the
  migrations' (forward-only DDL, versioned in ``busride_schema``), so an old database keeps its meaning.
* Batches go in with COPY into a temporary table, then one ``INSERT … ON CONFLICT DO UPDATE``: one round
  trip for the rows, idempotent on the key.
* `record_passes` upserts passes and recomputes the touched segments' aggregates from *all* their
  stored passes in ONE transaction, holding a per-segment advisory lock: two workers writing the same
  segment serialise on it, so the last aggregate written always covers every committed pass.
* Every call is one transaction run by `_run`: if the connection drops (database restart, failover)
  it reconnects with backoff and re-runs the whole transaction. A transaction that had committed
  before the drop is re-run as the same upserts, so nothing is lost and nothing counts twice.
* Segment geometry is kept twice: the GeoJSON text the pipeline gave (read back byte for byte, so
  maps and exports are the same as from SQLite) and a PostGIS ``geometry(LineString, 4326)`` with a
  GiST index for QGIS and spatial SQL.
* Aggregate properties are kept as the same sorted JSON text as SQLite (jsonb would reorder keys
  and change the exports' bytes); the QGIS views cast it to jsonb.
* Credentials never travel in the URL: `busride.storage.segments.open.open_store` refuses a password
  there; libpq finds it in PGPASSWORD, PGPASSFILE (~/.pgpass) or a service file.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, fields
from typing import Any, Callable, Iterable, Mapping, Sequence, TypeVar

from busride.core.output import json_safe
from busride.storage.segments.model import BUS_COLUMNS, PASS_COLUMNS, PASS_KEY, AggregateRecord, BusRecord, PassRecord, SegmentRecord
from busride.storage.segments.pgschema import MIGRATIONS, SCHEMA_VERSION, migrate
from busride.storage.segments.sqlite import StoreError

log = logging.getLogger(__name__)

T = TypeVar("T")

#: ``summarize(segment_id, passes)`` → the aggregate's properties (the pipeline's ``finalize``).
Summarize = Callable[[str, list[PassRecord]], dict[str, Any]]

# advisory lock class of busride's per-segment locks (pg_advisory_xact_lock(class, hashtext(id)))
_LOCK_CLASS = 1_651_536_228  # "busr" as a big-endian int32, so other applications' locks do not collide


def _num(v: float | None) -> float | None:
    """NaN is stored as NULL (as in SQLite; QGIS and SQL aggregates treat NULL as missing)."""
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)


def _unnum(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _same(v: Any) -> Any:
    return v


def _to_list(v: tuple[str, ...]) -> list[str]:
    return list(v)


def _to_tuple(v: Any) -> tuple[str, ...]:
    return tuple(v or ())


_CODECS: dict[str, tuple[Callable[[Any], Any], Callable[[Any], Any]]] = {
    "str": (_same, _same),
    "int": (int, int),
    "float": (_num, _unnum),
    "tuple[str, ...]": (_to_list, _to_tuple),
}
try:
    _PASS_CODECS = [(f.name, *_CODECS[str(f.type)]) for f in fields(PassRecord)]
except KeyError as exc:  # pragma: no cover - a programming error, caught by any test run
    raise TypeError(f"PassRecord field type {exc} has no PostgreSQL column codec") from None
_COLS = ",".join(PASS_COLUMNS)
_PASS_MERGE = (
    f"INSERT INTO passes ({_COLS}) SELECT {_COLS} FROM _incoming "
    f"ON CONFLICT ({', '.join(PASS_KEY)}) DO UPDATE SET "
    + ",".join(f"{c}=excluded.{c}" for c in PASS_COLUMNS if c not in PASS_KEY)
)
_AGG_COLS = "segment_id, properties, updated_at"


@dataclass(frozen=True)
class Retry:
    """How long a call keeps reconnecting when the database is away (restart, failover)."""

    deadline_s: float = 120.0
    #: the very first connection gives up sooner: a mistyped host should not hang a command for minutes
    first_connect_s: float = 30.0
    first_wait_s: float = 0.1
    max_wait_s: float = 2.0


def redact(url: str) -> str:
    """The URL for messages and logs (a password, if any slipped in, replaced)."""
    from urllib.parse import urlsplit, urlunsplit

    u = urlsplit(url)
    if u.password is None:
        return url
    host = u.hostname or ""
    netloc = f"{u.username or ''}:***@{host}" + (f":{u.port}" if u.port else "")
    return urlunsplit((u.scheme, netloc, u.path, u.query, u.fragment))


class PostgisStore:
    """The segment store on a PostgreSQL database with PostGIS. Safe for many writer processes.

    ``url`` is a libpq URL (``postgresql://user@host:port/db?sslmode=…``); ``clock`` gives
    ``updated_at`` (injectable for tests); ``retry`` bounds reconnecting."""

    #: other processes may write the same segments: the pipeline recomputes aggregates from the
    #: store inside `record_passes` instead of trusting its in-memory state
    shared = True

    def __init__(self, url: str, clock: Callable[[], float] = time.time, retry: Retry = Retry()) -> None:
        self.url = url
        self.label = redact(url)
        self._clock = clock
        self._retry = retry
        self._conn: Any = None
        self.reconnects = 0
        self._connected_once = False
        self._run(migrate)
        self._connected_once = True

    # --- connection -----------------------------------------------------------------------
    def _connect(self) -> Any:
        import psycopg

        try:
            conn = psycopg.connect(self.url, autocommit=True, application_name="busride", connect_timeout=10)
        except psycopg.OperationalError:
            raise
        except psycopg.Error as exc:  # pragma: no cover - bad URL syntax and the like
            raise StoreError(f"{self.label}: {exc}") from None
        return conn

    def _run(self, fn: Callable[[Any], T]) -> T:
        """``fn(conn)`` inside one transaction; on a lost connection, a deadlock or a serialization
        failure: reconnect (with backoff, up to the retry deadline) and run the whole of it again."""
        import psycopg
        from psycopg import errors

        budget = self._retry.deadline_s if self._connected_once else self._retry.first_connect_s
        deadline = time.monotonic() + budget
        wait = self._retry.first_wait_s
        while True:
            try:
                if self._conn is None or self._conn.closed:
                    self._conn = self._connect()
                with self._conn.transaction():
                    return fn(self._conn)
            except (errors.DeadlockDetected, errors.SerializationFailure) as exc:
                last: Exception = exc  # the other writer won: just run again
            except errors.InsufficientPrivilege as exc:  # a least-privilege role doing what it may not
                raise StoreError(f"{self.label}: {str(exc).strip().splitlines()[0]}") from None
            except errors.UndefinedFile as exc:  # CREATE EXTENSION postgis on a server without it
                raise StoreError(f"{self.label}: PostGIS is not installed on the server ({exc})") from None
            except (psycopg.OperationalError, errors.AdminShutdown, errors.CannotConnectNow) as exc:
                last = exc
                self._drop()
                if _is_auth_failure(exc):
                    raise StoreError(f"{self.label}: {str(exc).strip()}") from None
            if time.monotonic() + wait > deadline:
                raise StoreError(f"{self.label}: database unavailable for {budget:g} s ({str(last).strip()})")
            log.warning("segment store %s: %s; retrying in %.1f s", self.label, str(last).strip().splitlines()[0], wait)
            time.sleep(wait)  # backoff before the next connection attempt (the server is restarting)
            wait = min(wait * 2, self._retry.max_wait_s)
            self.reconnects += 1

    def _drop(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except Exception:
                pass
        self._conn = None

    # --- schema ---------------------------------------------------------------------------
    @property
    def schema_version(self) -> int:
        return self._run(lambda c: int(c.execute("SELECT max(version) FROM busride_schema").fetchone()[0]))

    # --- segments -------------------------------------------------------------------------
    def upsert_segments(self, segments: Iterable[SegmentRecord]) -> int:
        rows = [
            (s.segment_id, s.road_name, s.road_class, s.direction, float(s.chainage_from_m), float(s.chainage_to_m),
             float(s.length_m), json.dumps(s.geometry, separators=(",", ":")) if s.geometry else None)
            for s in segments
        ]

        def tx(c: Any) -> None:
            with c.cursor() as cur:
                cur.executemany(
                    """INSERT INTO segments (segment_id, road_name, road_class, direction, chainage_from_m,
                       chainage_to_m, length_m, geometry, geom)
                       VALUES (%s,%s,%s,%s,%s,%s,%s,%s,
                               CASE WHEN %s::text IS NULL THEN NULL ELSE ST_SetSRID(ST_GeomFromGeoJSON(%s::text), 4326) END)
                       ON CONFLICT (segment_id) DO UPDATE SET road_name=excluded.road_name, road_class=excluded.road_class,
                       direction=excluded.direction, chainage_from_m=excluded.chainage_from_m,
                       chainage_to_m=excluded.chainage_to_m, length_m=excluded.length_m, geometry=excluded.geometry,
                       geom=excluded.geom
                       WHERE segments.geometry IS DISTINCT FROM excluded.geometry OR segments.road_name <> excluded.road_name
                          OR segments.road_class <> excluded.road_class OR segments.direction <> excluded.direction
                          OR segments.chainage_from_m <> excluded.chainage_from_m
                          OR segments.chainage_to_m <> excluded.chainage_to_m OR segments.length_m <> excluded.length_m""",
                    [r + (r[7], r[7]) for r in rows],
                )

        if rows:
            self._run(tx)
        return len(rows)

    @staticmethod
    def _segment(row: tuple) -> SegmentRecord:
        return SegmentRecord(row[0], row[1], row[2], row[3], row[4], row[5], row[6], json.loads(row[7]) if row[7] else None)

    _SEG_SELECT = ("SELECT segment_id, road_name, road_class, direction, chainage_from_m, chainage_to_m, length_m, geometry "
                   "FROM segments")

    def segments(self) -> list[SegmentRecord]:
        rows = self._run(lambda c: c.execute(self._SEG_SELECT + " ORDER BY segment_id COLLATE \"C\"").fetchall())
        return [self._segment(r) for r in rows]

    def segment(self, segment_id: str) -> SegmentRecord | None:
        row = self._run(lambda c: c.execute(self._SEG_SELECT + " WHERE segment_id=%s", (segment_id,)).fetchone())
        return self._segment(row) if row else None

    # --- passes ---------------------------------------------------------------------------
    @staticmethod
    def _rows(passes: Iterable[PassRecord]) -> list[tuple]:
        return [tuple(to_sql(getattr(p, name)) for name, to_sql, _ in _PASS_CODECS) for p in passes]

    @staticmethod
    def _copy_in(c: Any, rows: list[tuple]) -> None:
        """Rows → the temp table ``_incoming`` (COPY) → passes (upsert on the natural key)."""
        c.execute("CREATE TEMP TABLE IF NOT EXISTS _incoming (LIKE passes) ON COMMIT DELETE ROWS")
        with c.cursor() as cur:
            with cur.copy(f"COPY _incoming ({_COLS}) FROM STDIN") as cp:
                for r in rows:
                    cp.write_row(r)
            # one row per key (a batch may carry a pass twice: the later version wins, as in SQLite)
            cur.execute("DELETE FROM _incoming a USING _incoming b WHERE a.ctid < b.ctid AND "
                        + " AND ".join(f"a.{k}=b.{k}" for k in PASS_KEY))
            cur.execute(_PASS_MERGE)

    def upsert_passes(self, passes: Iterable[PassRecord]) -> set[str]:
        """Insert or replace passes by natural key; returns the segment ids whose passes changed."""
        rows = self._rows(passes)
        if not rows:
            return set()
        self._run(lambda c: self._copy_in(c, rows))
        return {r[PASS_COLUMNS.index("segment_id")] for r in rows}

    def record_passes(self, passes: Iterable[PassRecord], summarize: Summarize) -> set[str]:
        """Upsert ``passes`` and, in the same transaction under per-segment locks, recompute every
        touched segment's aggregate from all its stored passes with ``summarize``."""
        rows = self._rows(passes)
        if not rows:
            return set()
        touched = sorted({r[PASS_COLUMNS.index("segment_id")] for r in rows})

        def tx(c: Any) -> None:
            # locks in hash order (the same order in every writer: no lock-order deadlock)
            c.execute("SELECT pg_advisory_xact_lock(%s, h) FROM (SELECT DISTINCT hashtext(s) AS h FROM unnest(%s::text[]) s "
                      "ORDER BY h) q", (_LOCK_CLASS, touched))
            self._copy_in(c, rows)
            stored = [self._pass(r) for r in c.execute(
                f"SELECT {_COLS} FROM passes WHERE segment_id = ANY(%s) ORDER BY segment_id COLLATE \"C\", t_enter_ns, "
                "bus_id COLLATE \"C\"", (touched,))]
            by_seg: dict[str, list[PassRecord]] = {}
            for p in stored:
                by_seg.setdefault(p.segment_id, []).append(p)
            self._write_aggregates(c, [AggregateRecord(sid, summarize(sid, by_seg.get(sid, []))) for sid in touched])

        self._run(tx)
        return set(touched)

    @staticmethod
    def _pass(row: tuple) -> PassRecord:
        return PassRecord(**{name: from_sql(v) for (name, _, from_sql), v in zip(_PASS_CODECS, row)})

    def passes(self, segment_id: str | None = None, usable_only: bool = False) -> list[PassRecord]:
        sql = f"SELECT {_COLS} FROM passes"
        where: list[str] = []
        args: list[Any] = []
        if segment_id is not None:
            where.append("segment_id=%s")
            args.append(segment_id)
        if usable_only:
            where.append("cardinality(flags)=0")
        if where:
            sql += " WHERE " + " AND ".join(where)
        # COLLATE "C": byte order, as SQLite sorts text (the exports must not depend on the server's locale)
        sql += ' ORDER BY segment_id COLLATE "C", t_enter_ns, bus_id COLLATE "C"'
        return [self._pass(r) for r in self._run(lambda c: c.execute(sql, args).fetchall())]

    def history(self, segment_id: str) -> list[PassRecord]:
        """Every pass over one segment, oldest first (usable or not: the planner sees why)."""
        return self.passes(segment_id)

    def pass_count(self) -> int:
        return int(self._run(lambda c: c.execute("SELECT count(*) FROM passes").fetchone()[0]))

    # --- aggregates -----------------------------------------------------------------------
    def _write_aggregates(self, c: Any, aggregates: Iterable[AggregateRecord]) -> None:
        now = self._clock()
        rows = []
        for a in aggregates:
            text = json.dumps(json_safe(a.properties), sort_keys=True, separators=(",", ":"))
            rows.append((a.segment_id, text, now, _num(a.properties.get("iri_m_per_km")), bool(a.properties.get("measured"))))
        if not rows:
            return
        with c.cursor() as cur:
            # unchanged content keeps its updated_at: changed_since stays meaningful
            cur.executemany(
                """INSERT INTO aggregates (segment_id, properties, updated_at, iri_m_per_km, measured)
                   VALUES (%s,%s,%s,%s,%s) ON CONFLICT (segment_id) DO UPDATE SET properties=excluded.properties,
                   updated_at=excluded.updated_at, iri_m_per_km=excluded.iri_m_per_km, measured=excluded.measured
                   WHERE aggregates.properties <> excluded.properties""",
                rows,
            )

    def upsert_aggregates(self, aggregates: Iterable[AggregateRecord]) -> None:
        aggs = list(aggregates)
        self._run(lambda c: self._write_aggregates(c, aggs))

    @staticmethod
    def _aggregate(row: tuple) -> AggregateRecord:
        return AggregateRecord(row[0], json.loads(row[1]), float(row[2]))

    def aggregates(self) -> list[AggregateRecord]:
        rows = self._run(lambda c: c.execute(f"SELECT {_AGG_COLS} FROM aggregates ORDER BY segment_id COLLATE \"C\"").fetchall())
        return [self._aggregate(r) for r in rows]

    def aggregate(self, segment_id: str) -> AggregateRecord | None:
        row = self._run(lambda c: c.execute(f"SELECT {_AGG_COLS} FROM aggregates WHERE segment_id=%s", (segment_id,)).fetchone())
        return self._aggregate(row) if row else None

    def worst(self, n: int, key: str = "iri_m_per_km", measured_only: bool = True) -> list[AggregateRecord]:
        """The n segments with the highest ``key`` (ties broken by segment id)."""
        if key == "iri_m_per_km":
            sql = f"SELECT {_AGG_COLS} FROM aggregates WHERE iri_m_per_km IS NOT NULL"
            if measured_only:
                sql += " AND measured"
            sql += ' ORDER BY iri_m_per_km DESC, segment_id COLLATE "C" LIMIT %s'
            return [self._aggregate(r) for r in self._run(lambda c: c.execute(sql, (int(n),)).fetchall())]
        rows = [a for a in self.aggregates() if (a.properties.get("measured") or not measured_only) and a.properties.get(key) is not None]
        rows.sort(key=lambda a: (-float(a.properties[key]), a.segment_id))
        return rows[: int(n)]

    def changed_since(self, t: float) -> list[AggregateRecord]:
        """Aggregates whose content changed at or after wall-clock time ``t`` (unix seconds)."""
        sql = f'SELECT {_AGG_COLS} FROM aggregates WHERE updated_at >= %s ORDER BY updated_at, segment_id COLLATE "C"'
        return [self._aggregate(r) for r in self._run(lambda c: c.execute(sql, (float(t),)).fetchall())]

    # --- per-bus table (fleet cross-calibration) ------------------------------------------
    def replace_buses(self, buses: Iterable[BusRecord]) -> None:
        """Replace the whole per-bus table in one transaction (stamped with the store's clock)."""
        now = self._clock()
        rows = [(b.bus_id, _num(b.gain), _num(b.gain_ci_low), _num(b.gain_ci_high), int(b.passes), int(b.shared_segments),
                 bool(b.drift_alarm), None if b.drift_at_ns is None else int(b.drift_at_ns), list(b.health),
                 _num(b.gain_before), now) for b in buses]

        def tx(c: Any) -> None:
            c.execute("DELETE FROM buses")
            with c.cursor() as cur:
                cur.executemany(f"INSERT INTO buses ({','.join(BUS_COLUMNS)}) VALUES ({','.join(['%s'] * len(BUS_COLUMNS))})",
                                rows)

        self._run(tx)

    def recompute_segments(self, segment_ids: Iterable[str], summarize: Summarize) -> int:
        """Recompute these segments' aggregates from all their stored passes under the per-segment
        locks `record_passes` takes, in one transaction: a worker committing a pass on one of them
        meanwhile is either seen or recomputes after us, never overwritten by a stale aggregate."""
        ids = sorted(set(segment_ids))
        if not ids:
            return 0

        def tx(c: Any) -> None:
            c.execute("SELECT pg_advisory_xact_lock(%s, h) FROM (SELECT DISTINCT hashtext(s) AS h FROM unnest(%s::text[]) s "
                      "ORDER BY h) q", (_LOCK_CLASS, ids))
            by_seg: dict[str, list[PassRecord]] = {}
            for r in c.execute(f"SELECT {_COLS} FROM passes WHERE segment_id = ANY(%s) ORDER BY segment_id COLLATE \"C\", "
                               "t_enter_ns, bus_id COLLATE \"C\"", (ids,)):
                p = self._pass(r)
                by_seg.setdefault(p.segment_id, []).append(p)
            self._write_aggregates(c, [AggregateRecord(sid, summarize(sid, by_seg.get(sid, []))) for sid in ids])

        self._run(tx)
        return len(ids)

    def merge_bus_health(self, health: Mapping[str, Sequence[str]], kinds: Sequence[str]) -> None:
        """For each bus of ``health``: its flags of ``kinds`` become the given ones, its other flags
        stay; a bus not in the table gets a row of its own (gain 1). One transaction, rows locked."""
        kind = set(kinds)
        now = self._clock()

        def tx(c: Any) -> None:
            for bus, flags in sorted(health.items()):
                row = c.execute("SELECT health FROM buses WHERE bus_id = %s FOR UPDATE", (bus,)).fetchone()
                new = sorted({f for f in (row[0] or () if row else ()) if f not in kind} | set(flags))
                if row is None:
                    b = BusRecord(bus)
                    c.execute(f"INSERT INTO buses ({','.join(BUS_COLUMNS)}) VALUES ({','.join(['%s'] * len(BUS_COLUMNS))}) "
                              "ON CONFLICT (bus_id) DO UPDATE SET health = EXCLUDED.health, updated_at = EXCLUDED.updated_at",
                              (bus, _num(b.gain), _num(b.gain_ci_low), _num(b.gain_ci_high), 0, 0, False, None, new,
                               _num(b.gain_before), now))
                else:
                    c.execute("UPDATE buses SET health = %s, updated_at = %s WHERE bus_id = %s", (new, now, bus))

        self._run(tx)

    def buses(self) -> list[BusRecord]:
        """The per-bus table, by bus id (empty until a fleet calibration ran)."""
        rows = self._run(lambda c: c.execute(f'SELECT {",".join(BUS_COLUMNS)} FROM buses ORDER BY bus_id COLLATE "C"').fetchall())
        return [BusRecord(r[0], _unnum(r[1]), _unnum(r[2]), _unnum(r[3]), int(r[4]), int(r[5]), bool(r[6]),
                          None if r[7] is None else int(r[7]), tuple(r[8] or ()), _unnum(r[9]), float(r[10])) for r in rows]

    def close(self) -> None:
        self._drop()

    def __enter__(self) -> "PostgisStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _is_auth_failure(exc: Exception) -> bool:
    """A wrong password or an unknown role/database does not get better by retrying."""
    text = str(exc)
    return any(s in text for s in ("password authentication failed", "no password supplied", "does not exist",
                                   "no pg_hba.conf entry", "permission denied"))


__all__ = ["MIGRATIONS", "PostgisStore", "Retry", "SCHEMA_VERSION", "Summarize", "redact"]
