"""Per-stream dedupe state, persisted incrementally so that a restart neither loses nor double-counts.

Per (fleet, bus, stream, epoch) — the epoch is the edge spool's id (docs/wire.md), 0 for senders
without one: ``seen`` (every seq archived, as ranges: the high-water mark plus the holes below it),
``gaps`` (seqs declared lost: by timeout or reported by the edge), ``next`` (the next seq to hand to
the pipeline) and the validation history (last seq/time/position); in memory only, ``recent`` (the
last few thousand seqs' times and payload hashes, for the identity checks of `busride.ingest.streams`).

On disk (the state directory, docs/ingest.md): a snapshot ``ingest-state.json`` (generation g) and
an append-only journal ``ingest-state.<g>.log``. `IngestState.save` appends one JSON line per
stream that changed since the last save plus a mark line, then fsyncs: the bytes written follow
what changed, not how many streams exist. When the journal outgrows the snapshot it is compacted:
snapshot g+1 written atomically (tmp + fsync + rename), then journal g+1 started, journal g
removed. A crash at any point leaves a readable state: a torn last journal line is ignored (the
state then *lags*, which is safe, below), and a journal whose generation is not the snapshot's is
stale and ignored.

Crash consistency: each save follows a ``flush_durable()``, so the state never claims a seq the
archive does not hold durably. It may *lag* the archive (a crash between an archive flush — or a
chunk the writer cut on its own — and the state write); `IngestState.load` closes that lag by
re-reading the archive files from the one that was open when the state was written: their (bus,
stream, epoch, seq) go into ``seen``. Adding a seq twice is a no-op, so the replay of the tail is
idempotent. With no state at all the whole archive is read: the archive alone is enough.

One ingest per state directory: `IngestState` holds an exclusive ``fcntl.flock`` on
``ingest-state.lock`` (with its pid in it) for its lifetime; a second one fails at start
(`StateBusy`, naming the holder's pid).
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

from busride.core.errors import UserError
from busride.ingest.seqset import SeqSet
from busride.ingest.streams import Recent
from busride.ingest.validate import StreamHistory

log = logging.getLogger(__name__)

STATE_FILE = "ingest-state.json"
LOCK_FILE = "ingest-state.lock"
STATE_VERSION = 2
#: Compact when the journal is larger than this many times the snapshot (and at least MIN bytes).
COMPACT_RATIO = 2.0
COMPACT_MIN_BYTES = 1 << 20

StreamKey = tuple[str, str, str, int]  # (fleet, bus, stream, epoch)


class StateBusy(UserError):
    """Another ingest holds the state directory."""


def stream_id(fleet: str, bus: str, stream: str, epoch: int = 0) -> str:
    """``fleet/bus/stream`` or, with an epoch, ``fleet/bus/stream@<16 hex>`` (logs, state file)."""
    return f"{fleet}/{bus}/{stream}" + (f"@{epoch:016x}" if epoch else "")


def parse_stream_id(sid: str) -> StreamKey:
    path, _, ep = sid.partition("@")
    fleet, bus, stream = path.split("/")
    return fleet, bus, stream, int(ep, 16) if ep else 0


@dataclass
class StreamState:
    fleet: str
    bus: str
    stream: str
    epoch: int = 0
    seen: SeqSet = field(default_factory=SeqSet)
    gaps: SeqSet = field(default_factory=SeqSet)
    next: int | None = None  # next seq to deliver in order (None: not started)
    history: StreamHistory = field(default_factory=StreamHistory)
    last_delivered_t_ns: int = 0
    # not persisted:
    recent: Recent = field(default_factory=Recent)  # times and payload hashes of the last seqs (identity checks)
    buffer: dict = field(default_factory=dict)  # seq -> Decoded, held until the hole below fills
    hole_since_ns: int | None = None
    start_pending: tuple[int, int] | None = None  # (first seq, since ns): seqs below first still awaited

    @property
    def id(self) -> str:
        return stream_id(self.fleet, self.bus, self.stream, self.epoch)

    @property
    def key(self) -> StreamKey:
        return self.fleet, self.bus, self.stream, self.epoch

    def advance_over_known(self) -> None:
        """Move ``next`` past seqs already archived (earlier run) or declared lost, if not buffered."""
        if self.next is None:
            return
        while True:
            if self.next in self.buffer:
                return
            r = self.seen.range_containing(self.next) or self.gaps.range_containing(self.next)
            if r is None:
                return
            self.next = r[1] + 1

    def to_json(self) -> dict:
        h = self.history
        return {"seen": self.seen.ranges(), "gaps": self.gaps.ranges(), "next": self.next,
                "last_seq": h.last_seq, "last_t_ns": h.last_t_ns, "last_lat": None if h.last_lat != h.last_lat else h.last_lat,
                "last_lon": None if h.last_lon != h.last_lon else h.last_lon, "last_delivered_t_ns": self.last_delivered_t_ns}

    @staticmethod
    def from_json(sid: str, obj: dict) -> "StreamState":
        fleet, bus, stream, epoch = parse_stream_id(sid)
        nan = float("nan")
        hist = StreamHistory(int(obj.get("last_seq", 0)), int(obj.get("last_t_ns", 0)),
                             nan if obj.get("last_lat") is None else float(obj["last_lat"]),
                             nan if obj.get("last_lon") is None else float(obj["last_lon"]))
        return StreamState(fleet, bus, stream, epoch, SeqSet(obj.get("seen", [])), SeqSet(obj.get("gaps", [])), obj.get("next"),
                           hist, int(obj.get("last_delivered_t_ns", 0)))


# json.dumps(obj, separators=…) builds a new encoder on every call: a quarter of a journal line's
# cost, and a save writes a line per active stream (every stream of a moving fleet, twice a second)
_COMPACT = json.JSONEncoder(separators=(",", ":"))


class IngestState:
    """All streams' state + where in the archive it was last made consistent."""

    def __init__(self, state_dir: str | os.PathLike) -> None:
        self.dir = Path(state_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / STATE_FILE
        self._lock_fd = _lock(self.dir / LOCK_FILE)
        self.streams: dict[StreamKey, StreamState] = {}
        self.archive_mark: str | None = None  # name of the archive file open at the last save
        self.generation = 0
        self.dirty: set[StreamKey] = set()
        self.bytes_written = 0  # snapshot + journal bytes since start (tests, stats)
        self._journal = None
        self._journal_bytes = 0
        self._snapshot_bytes = 0

    def get(self, fleet: str, bus: str, stream: str, epoch: int = 0) -> StreamState:
        k = (fleet, bus, stream, epoch)
        s = self.streams.get(k)
        if s is None:
            s = self.streams[k] = StreamState(fleet, bus, stream, epoch)
            self.dirty.add(k)
        return s

    def touch(self, st: StreamState) -> None:
        """``st`` changed: the next save writes it."""
        self.dirty.add(st.key)

    def journal_path(self, generation: int | None = None) -> Path:
        return self.dir / f"ingest-state.{self.generation if generation is None else generation}.log"

    def save(self, archive_mark: str | None) -> None:
        """Append the streams changed since the last save and the archive mark; fsync. Compacts
        the journal into a new snapshot when it has outgrown it."""
        if not self.dirty and archive_mark == self.archive_mark and self._journal is not None:
            return
        self.archive_mark = archive_mark
        if self._journal is None:
            self._open_journal()
        if self._journal_bytes > max(COMPACT_MIN_BYTES, COMPACT_RATIO * self._snapshot_bytes):
            self.compact()
            return
        enc = _COMPACT.encode
        lines = [enc({"s": k, **self.streams[key].to_json()})
                 for key in sorted(self.dirty) if key in self.streams for k in (self.streams[key].id,)]
        lines.append(enc({"mark": archive_mark}))
        data = ("\n".join(lines) + "\n").encode()
        self._journal.write(data)
        self._journal.flush()
        os.fsync(self._journal.fileno())
        self._journal_bytes += len(data)
        self.bytes_written += len(data)
        self.dirty.clear()

    def compact(self) -> None:
        """Snapshot generation g+1 (atomic), then journal g+1; journal g removed."""
        gen = self.generation + 1
        obj = {"version": STATE_VERSION, "generation": gen, "archive_mark": self.archive_mark,
               "streams": {s.id: s.to_json() for s in self.streams.values()}}
        data = json.dumps(obj, separators=(",", ":")).encode()
        tmp = self.path.with_suffix(".json.tmp")
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        _fsync_dir(self.dir)
        old = self.journal_path()
        if self._journal is not None:
            self._journal.close()
        self.generation = gen
        self._journal = None
        self._open_journal()
        self._snapshot_bytes = len(data)
        self.bytes_written += len(data)
        self.dirty.clear()
        try:
            os.remove(old)
        except FileNotFoundError:
            pass

    def _open_journal(self) -> None:
        new = not self.journal_path().exists()
        self._journal = open(self.journal_path(), "ab")
        self._journal_bytes = self._journal.tell()
        if new:
            _fsync_dir(self.dir)

    def close(self) -> None:
        """Close the journal and release the directory lock (the process exit does that too)."""
        if self._journal is not None:
            self._journal.close()
            self._journal = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor drops the flock
            self._lock_fd = None

    def load(self, archive_dir: str | os.PathLike | None) -> dict:
        """Read the snapshot and its journal (if any), then fold in the archive tail they may lag behind.

        Returns counts for the log: streams loaded, archive files and messages re-read.
        """
        stats = {"streams": 0, "files_rescanned": 0, "messages_rescanned": 0, "state_file": self.path.exists(),
                 "journal_lines": 0}
        snapshot_ok = not self.path.exists()
        if self.path.exists():
            try:
                obj = json.loads(self.path.read_text())
                if obj.get("version") not in (1, STATE_VERSION):  # 1: whole-file state, no epochs (= generation 0)
                    raise ValueError(f"state version {obj.get('version')!r}")
                for sid, so in obj.get("streams", {}).items():
                    s = StreamState.from_json(sid, so)
                    self.streams[s.key] = s
                self.archive_mark = obj.get("archive_mark")
                self.generation = int(obj.get("generation", 0))
                self._snapshot_bytes = self.path.stat().st_size
                snapshot_ok = True
            except (ValueError, KeyError, TypeError, OSError) as exc:
                log.error("state file %s unreadable (%s): rebuilding dedupe state from the whole archive", self.path, exc)
                self.streams.clear()
                self.archive_mark = None
                self.generation = 0
        if snapshot_ok:
            stats["journal_lines"] = self._replay_journal()
        stats["streams"] = len(self.streams)
        for old in self.dir.glob("ingest-state.*.log"):  # stale generations (a crash inside compact)
            if old != self.journal_path():
                old.unlink(missing_ok=True)
        if archive_dir is not None:
            self._fold_archive(Path(archive_dir), stats)
        for s in self.streams.values():
            s.advance_over_known()
        self.dirty = set(self.streams)  # the first save writes them all into this generation's journal
        return stats

    def _replay_journal(self) -> int:
        path = self.journal_path()
        if not path.exists():
            return 0
        n = good = 0
        with open(path, "rb+") as f:
            for raw in f:
                try:
                    if not raw.endswith(b"\n"):
                        raise ValueError("no newline")
                    obj = json.loads(raw)
                    if "mark" in obj:
                        self.archive_mark = obj["mark"]
                    else:
                        s = StreamState.from_json(obj.pop("s"), obj)
                        self.streams[s.key] = s
                    n += 1
                    good += len(raw)
                except (ValueError, KeyError, TypeError, AttributeError):
                    # a torn tail (kill -9 mid-append): it was never fsynced, so never relied on; cut it
                    # off so later appends follow good lines (the archive fold repairs the lag)
                    log.warning("state journal %s: torn line %d cut off", path, n + 1)
                    f.truncate(good)
                    break
        return n

    def _fold_archive(self, archive_dir: Path, stats: dict) -> None:
        from busride.storage.archive.records import GAPS_TOPIC, Gap
        from busride.storage.archive.scan import scan

        from busride.ingest.streams import payload_hash

        files = sorted(archive_dir.glob("*.mcap"))
        if self.archive_mark is not None:
            files = [f for f in files if f.name >= self.archive_mark]
        for path in files:
            stats["files_rescanned"] += 1
            for sm in scan(path):
                meta = sm.channel.metadata
                m = sm.message
                if sm.channel.topic == GAPS_TOPIC:
                    try:
                        g = Gap.FromString(m.data)
                        self.get(g.fleet, g.bus, g.stream, g.epoch).gaps.add_range(g.first_seq, g.last_seq)
                    except Exception:
                        pass
                    continue
                if "bus" not in meta or "stream" not in meta or "fleet" not in meta:
                    continue
                seq = m.sequence  # MCAP sequence = wire seq (uint32 in MCAP: ~180 years of blocks per stream)
                try:
                    epoch = int(meta.get("epoch", "0"), 16)
                except ValueError:
                    continue
                s = self.get(meta["fleet"], meta["bus"], meta["stream"], epoch)
                if s.seen.add(seq):
                    stats["messages_rescanned"] += 1
                s.recent.add(seq, m.publish_time, payload_hash(m.data))  # conflicts stay detectable after a restart
                if seq >= s.history.last_seq:
                    s.history.last_seq, s.history.last_t_ns = seq, m.publish_time
                    s.history.last_lat = s.history.last_lon = float("nan")  # position unknown: skip one jump check
                if s.next is None:
                    s.next = seq


def _fsync_dir(d: Path) -> None:
    fd = os.open(d, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _lock(path: Path) -> int:
    """Hold an exclusive flock on ``path`` (pid written in it) or raise StateBusy naming the holder."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
        finally:
            os.close(fd)
        raise StateBusy(f"ingest state directory {path.parent} is in use by another ingest (pid {holder}); "
                        "give each ingest its own --state") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd
