"""SQLite implementation of the segment store: one file, WAL journal, schema versioned with
``PRAGMA user_version`` and forward-only migrations.

Why these choices:
* Passes are keyed by their natural key (bus_id, segment_id, t_enter_ns): a re-sent or replayed pass
  is an UPSERT onto the same row, so the store's content has an exactly-once effect whatever the
  delivery guarantee upstream.
* Every query orders explicitly (segment_id, then time, then bus) so output is deterministic.
* ``changed_since`` works on ``updated_at`` (wall-clock seconds when the aggregate row last changed
  its content); rewriting an identical aggregate does not bump it.
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from dataclasses import fields
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from busride.core.errors import UserError
from busride.core.output import json_safe
from busride.storage.segments.model import BUS_COLUMNS, PASS_COLUMNS, PASS_KEY, AggregateRecord, BusRecord, PassRecord, SegmentRecord

SCHEMA_VERSION = 3


class StoreError(UserError):
    """A file that is not a segment store this busride can open (the user can point elsewhere)."""

# Forward migrations: MIGRATIONS[v] takes a database at version v to v + 1.
MIGRATIONS: dict[int, list[str]] = {
    0: [
        """CREATE TABLE segments (
            segment_id TEXT PRIMARY KEY,
            road_name TEXT NOT NULL DEFAULT '',
            road_class TEXT NOT NULL DEFAULT '',
            direction TEXT NOT NULL DEFAULT '',
            chainage_from_m REAL NOT NULL DEFAULT 0,
            chainage_to_m REAL NOT NULL DEFAULT 0,
            length_m REAL NOT NULL DEFAULT 0,
            geometry TEXT
        )""",
        """CREATE TABLE passes (
            bus_id TEXT NOT NULL,
            segment_id TEXT NOT NULL,
            t_enter_ns INTEGER NOT NULL,
            t_exit_ns INTEGER NOT NULL,
            bus_type TEXT NOT NULL DEFAULT '',
            speed_kmh REAL, speed_sd_kmh REAL, coverage REAL, gps_quality REAL, sigma_t_s REAL,
            bri_m_s2 REAL, vdv_m_s175 REAL, iri_m_per_km REAL, iri_sigma REAL,
            ride_quality_class TEXT NOT NULL DEFAULT '',
            lta_class TEXT NOT NULL DEFAULT '',
            flags TEXT NOT NULL DEFAULT '',
            PRIMARY KEY (bus_id, segment_id, t_enter_ns)
        ) WITHOUT ROWID""",
        "CREATE INDEX passes_by_segment ON passes (segment_id, t_enter_ns)",
        """CREATE TABLE aggregates (
            segment_id TEXT PRIMARY KEY,
            properties TEXT NOT NULL,
            updated_at REAL NOT NULL
        )""",
    ],
    # v2: planners ask "what changed since T" and "worst N": index both.
    1: [
        "CREATE INDEX aggregates_by_update ON aggregates (updated_at)",
        "ALTER TABLE aggregates ADD COLUMN iri_m_per_km REAL",
        "ALTER TABLE aggregates ADD COLUMN measured INTEGER NOT NULL DEFAULT 0",
        "CREATE INDEX aggregates_by_iri ON aggregates (measured, iri_m_per_km)",
    ],
    # v3: every estimator's result per pass (docs/estimators.md); old passes read NaN / ''
    2: [
        "ALTER TABLE passes ADD COLUMN iri_ratio_m_per_km REAL",
        "ALTER TABLE passes ADD COLUMN iri_ratio_sigma REAL",
        "ALTER TABLE passes ADD COLUMN iri_reconstruction_m_per_km REAL",
        "ALTER TABLE passes ADD COLUMN iri_reconstruction_sigma REAL",
        "ALTER TABLE passes ADD COLUMN estimator TEXT NOT NULL DEFAULT ''",
    ],
}

def _num(v: float | None) -> float | None:
    """SQLite has no NaN: store it as NULL and read NULL back as NaN."""
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)


def _unnum(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _join_flags(flags: tuple[str, ...]) -> str:
    return ";".join(flags)


def _split_flags(text: str) -> tuple[str, ...]:
    return tuple(f for f in text.split(";") if f)


def _same(v: Any) -> Any:
    return v


# How each field type of the pass model goes into a column and back (to_sql, from_sql). A field
# of a type not listed here fails at import: a new field must say how it is stored. The table
# itself is the migrations' (forward-only DDL, never derived, so an old file keeps its meaning);
# tests check it holds exactly these columns.
_CODECS: dict[str, tuple[Callable[[Any], Any], Callable[[Any], Any]]] = {
    "str": (_same, _same),
    "int": (int, int),
    "float": (_num, _unnum),
    "tuple[str, ...]": (_join_flags, _split_flags),
}
try:
    _PASS_CODECS = [(f.name, *_CODECS[str(f.type)]) for f in fields(PassRecord)]
except KeyError as exc:  # pragma: no cover - a programming error, caught by any test run
    raise TypeError(f"PassRecord field type {exc} has no SQLite column codec") from None
_PASS_SELECT = ",".join(PASS_COLUMNS)
_PASS_UPSERT = (
    f"INSERT INTO passes ({_PASS_SELECT}) VALUES ({','.join('?' * len(PASS_COLUMNS))}) "
    f"ON CONFLICT({', '.join(PASS_KEY)}) DO UPDATE SET "
    + ",".join(f"{c}=excluded.{c}" for c in PASS_COLUMNS if c not in PASS_KEY)
)


class SegmentStore:
    """The segment store on one SQLite file. Safe to open from several processes (WAL); one
    writer at a time, as SQLite allows. ``clock`` gives ``updated_at`` (injectable for tests)."""

    #: one writer at a time: an in-process aggregate state stays true (see PostgisStore.shared)
    shared = False

    def __init__(self, path: str | Path, clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self.label = str(self.path)
        self._clock = clock
        try:
            self._db = sqlite3.connect(str(self.path), timeout=30.0, isolation_level=None, check_same_thread=False)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._migrate()
            self._ensure_bus_table()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path}: not a busride segment store ({exc})") from exc

    # --- schema ---------------------------------------------------------------------------
    @property
    def schema_version(self) -> int:
        return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    def _migrate(self) -> None:
        version = self.schema_version
        if version > SCHEMA_VERSION:
            raise StoreError(f"{self.path}: schema version {version} is newer than this busride ({SCHEMA_VERSION})")
        while version < SCHEMA_VERSION:
            with self._tx():
                for stmt in MIGRATIONS[version]:
                    self._db.execute(stmt)
                version += 1
                self._db.execute(f"PRAGMA user_version={version}")

    def _tx(self):
        return _Transaction(self._db)

    # --- segments -------------------------------------------------------------------------
    def upsert_segments(self, segments: Iterable[SegmentRecord]) -> int:
        rows = [
            (s.segment_id, s.road_name, s.road_class, s.direction, float(s.chainage_from_m), float(s.chainage_to_m),
             float(s.length_m), json.dumps(s.geometry, separators=(",", ":")) if s.geometry else None)
            for s in segments
        ]
        with self._tx():
            self._db.executemany(
                """INSERT INTO segments VALUES (?,?,?,?,?,?,?,?)
                   ON CONFLICT(segment_id) DO UPDATE SET road_name=excluded.road_name, road_class=excluded.road_class,
                   direction=excluded.direction, chainage_from_m=excluded.chainage_from_m,
                   chainage_to_m=excluded.chainage_to_m, length_m=excluded.length_m, geometry=excluded.geometry""",
                rows,
            )
        return len(rows)

    @staticmethod
    def _segment(row: tuple) -> SegmentRecord:
        return SegmentRecord(row[0], row[1], row[2], row[3], row[4], row[5], row[6], json.loads(row[7]) if row[7] else None)

    def segments(self) -> list[SegmentRecord]:
        return [self._segment(r) for r in self._db.execute("SELECT * FROM segments ORDER BY segment_id")]

    def segment(self, segment_id: str) -> SegmentRecord | None:
        row = self._db.execute("SELECT * FROM segments WHERE segment_id=?", (segment_id,)).fetchone()
        return self._segment(row) if row else None

    # --- passes ---------------------------------------------------------------------------
    def upsert_passes(self, passes: Iterable[PassRecord]) -> set[str]:
        """Insert or replace passes by natural key; returns the segment ids whose passes changed."""
        rows = [tuple(to_sql(getattr(p, name)) for name, to_sql, _ in _PASS_CODECS) for p in passes]
        if not rows:
            return set()
        with self._tx():
            self._db.executemany(_PASS_UPSERT, rows)
        return {r[PASS_COLUMNS.index("segment_id")] for r in rows}

    def record_passes(self, passes: Iterable[PassRecord],
                      summarize: Callable[[str, list[PassRecord]], dict[str, Any]]) -> set[str]:
        """Upsert ``passes`` and, in the same transaction (SQLite has one writer at a time), recompute
        every touched segment's aggregate from all its stored passes with ``summarize``."""
        rows = [tuple(to_sql(getattr(p, name)) for name, to_sql, _ in _PASS_CODECS) for p in passes]
        if not rows:
            return set()
        touched = sorted({r[PASS_COLUMNS.index("segment_id")] for r in rows})
        with self._tx():
            self._db.executemany(_PASS_UPSERT, rows)
            aggs = [AggregateRecord(sid, summarize(sid, self._passes_of(sid))) for sid in touched]
            self._write_aggregates(aggs)
        return set(touched)

    def _passes_of(self, segment_id: str) -> list[PassRecord]:
        sql = f"SELECT {_PASS_SELECT} FROM passes WHERE segment_id=? ORDER BY segment_id, t_enter_ns, bus_id"
        return [self._pass(r) for r in self._db.execute(sql, (segment_id,))]

    @staticmethod
    def _pass(row: tuple) -> PassRecord:
        return PassRecord(**{name: from_sql(v) for (name, _, from_sql), v in zip(_PASS_CODECS, row)})

    def passes(self, segment_id: str | None = None, usable_only: bool = False) -> list[PassRecord]:
        sql = f"SELECT {_PASS_SELECT} FROM passes"
        where, args = [], []
        if segment_id is not None:
            where.append("segment_id=?")
            args.append(segment_id)
        if usable_only:
            where.append("flags=''")
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY segment_id, t_enter_ns, bus_id"
        return [self._pass(r) for r in self._db.execute(sql, args)]

    def history(self, segment_id: str) -> list[PassRecord]:
        """Every pass over one segment, oldest first (usable or not: the planner sees why)."""
        return self.passes(segment_id)

    def pass_count(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM passes").fetchone()[0])

    # --- aggregates -----------------------------------------------------------------------
    def upsert_aggregates(self, aggregates: Iterable[AggregateRecord]) -> None:
        with self._tx():
            self._write_aggregates(aggregates)

    def _write_aggregates(self, aggregates: Iterable[AggregateRecord]) -> None:
        """(inside the caller's transaction)"""
        now = self._clock()
        for a in aggregates:
            text = json.dumps(json_safe(a.properties), sort_keys=True, separators=(",", ":"))
            old = self._db.execute("SELECT properties FROM aggregates WHERE segment_id=?", (a.segment_id,)).fetchone()
            if old and old[0] == text:
                continue  # unchanged content keeps its updated_at: changed_since stays meaningful
            iri = _num(a.properties.get("iri_m_per_km"))
            measured = 1 if a.properties.get("measured") else 0
            self._db.execute(
                """INSERT INTO aggregates (segment_id, properties, updated_at, iri_m_per_km, measured)
                   VALUES (?,?,?,?,?) ON CONFLICT(segment_id) DO UPDATE SET properties=excluded.properties,
                   updated_at=excluded.updated_at, iri_m_per_km=excluded.iri_m_per_km, measured=excluded.measured""",
                (a.segment_id, text, now, iri, measured),
            )

    @staticmethod
    def _aggregate(row: tuple) -> AggregateRecord:
        return AggregateRecord(row[0], json.loads(row[1]), float(row[2]))

    def aggregates(self) -> list[AggregateRecord]:
        return [self._aggregate(r) for r in self._db.execute("SELECT segment_id, properties, updated_at FROM aggregates ORDER BY segment_id")]

    def aggregate(self, segment_id: str) -> AggregateRecord | None:
        row = self._db.execute("SELECT segment_id, properties, updated_at FROM aggregates WHERE segment_id=?", (segment_id,)).fetchone()
        return self._aggregate(row) if row else None

    def worst(self, n: int, key: str = "iri_m_per_km", measured_only: bool = True) -> list[AggregateRecord]:
        """The n segments with the highest ``key`` (ties broken by segment id)."""
        if key == "iri_m_per_km":
            sql = "SELECT segment_id, properties, updated_at FROM aggregates WHERE iri_m_per_km IS NOT NULL"
            if measured_only:
                sql += " AND measured=1"
            sql += " ORDER BY iri_m_per_km DESC, segment_id LIMIT ?"
            return [self._aggregate(r) for r in self._db.execute(sql, (int(n),))]
        rows = [a for a in self.aggregates() if (a.properties.get("measured") or not measured_only) and a.properties.get(key) is not None]
        rows.sort(key=lambda a: (-float(a.properties[key]), a.segment_id))
        return rows[: int(n)]

    def changed_since(self, t: float) -> list[AggregateRecord]:
        """Aggregates whose content changed at or after wall-clock time ``t`` (unix seconds)."""
        sql = "SELECT segment_id, properties, updated_at FROM aggregates WHERE updated_at >= ? ORDER BY updated_at, segment_id"
        return [self._aggregate(r) for r in self._db.execute(sql, (float(t),))]

    # --- per-bus table (fleet cross-calibration) ------------------------------------------
    def _ensure_bus_table(self) -> None:
        """The per-bus table is derived data (recomputed whole from the passes), so it is created when
        absent rather than by a numbered migration: an older store gains it, nothing else changes."""
        if self._db.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name='buses'").fetchone() is None:
            with self._tx():
                self._db.execute(BUS_TABLE_DDL)

    def replace_buses(self, buses: Iterable[BusRecord]) -> None:
        """Replace the whole per-bus table in one transaction (stamped with the store's clock)."""
        now = self._clock()
        rows = [(b.bus_id, _num(b.gain), _num(b.gain_ci_low), _num(b.gain_ci_high), int(b.passes), int(b.shared_segments),
                 1 if b.drift_alarm else 0, None if b.drift_at_ns is None else int(b.drift_at_ns), _join_flags(b.health),
                 _num(b.gain_before), now) for b in buses]
        with self._tx():
            self._db.execute("DELETE FROM buses")
            self._db.executemany(f"INSERT INTO buses ({','.join(BUS_COLUMNS)}) VALUES ({','.join('?' * len(BUS_COLUMNS))})",
                                 rows)

    def recompute_segments(self, segment_ids: Iterable[str],
                           summarize: Callable[[str, list[PassRecord]], dict[str, Any]]) -> int:
        """Recompute these segments' aggregates from all their stored passes, in one transaction
        (e.g. after new bus gains); returns how many."""
        ids = sorted(set(segment_ids))
        with self._tx():
            self._write_aggregates([AggregateRecord(sid, summarize(sid, self._passes_of(sid))) for sid in ids])
        return len(ids)

    def merge_bus_health(self, health: Mapping[str, Sequence[str]], kinds: Sequence[str]) -> None:
        """For each bus of ``health``: its flags of ``kinds`` become the given ones, its other flags
        stay; a bus not in the table gets a row of its own (gain 1). One transaction."""
        kind = set(kinds)
        now = self._clock()
        with self._tx():
            for bus, flags in sorted(health.items()):
                row = self._db.execute("SELECT health FROM buses WHERE bus_id = ?", (bus,)).fetchone()
                new = tuple(sorted({f for f in (_split_flags(row[0]) if row else ()) if f not in kind} | set(flags)))
                if row is None:
                    b = BusRecord(bus, health=new)
                    self._db.execute(f"INSERT INTO buses ({','.join(BUS_COLUMNS)}) VALUES ({','.join('?' * len(BUS_COLUMNS))})",
                                     (b.bus_id, _num(b.gain), _num(b.gain_ci_low), _num(b.gain_ci_high), 0, 0, 0, None,
                                      _join_flags(new), _num(b.gain_before), now))
                else:
                    self._db.execute("UPDATE buses SET health = ?, updated_at = ? WHERE bus_id = ?", (_join_flags(new), now, bus))

    def buses(self) -> list[BusRecord]:
        """The per-bus table, by bus id (empty until a fleet calibration ran)."""
        rows = self._db.execute(f"SELECT {','.join(BUS_COLUMNS)} FROM buses ORDER BY bus_id").fetchall()
        return [BusRecord(r[0], _unnum(r[1]), _unnum(r[2]), _unnum(r[3]), int(r[4]), int(r[5]), bool(r[6]),
                          None if r[7] is None else int(r[7]), _split_flags(r[8]), _unnum(r[9]), float(r[10])) for r in rows]

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> "SegmentStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


BUS_TABLE_DDL = """CREATE TABLE buses (
    bus_id TEXT PRIMARY KEY,
    gain REAL, gain_ci_low REAL, gain_ci_high REAL,
    passes INTEGER NOT NULL DEFAULT 0,
    shared_segments INTEGER NOT NULL DEFAULT 0,
    drift_alarm INTEGER NOT NULL DEFAULT 0,
    drift_at_ns INTEGER,
    health TEXT NOT NULL DEFAULT '',
    gain_before REAL,
    updated_at REAL NOT NULL
)"""


class _Transaction:
    """BEGIN IMMEDIATE … COMMIT/ROLLBACK (autocommit connection: we control transactions)."""

    def __init__(self, db: sqlite3.Connection) -> None:
        self._db = db

    def __enter__(self) -> None:
        self._db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type, exc, tb) -> None:
        self._db.execute("COMMIT" if exc_type is None else "ROLLBACK")
