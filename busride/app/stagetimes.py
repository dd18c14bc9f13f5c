"""Where a worker's time goes, and how late the map is: counters for the status (and the benchmark).

* **Busy time per stage** (cumulative CPU seconds of the calling thread inside the stage's calls,
  `time.thread_time`: wall time would also count waiting for the GIL or for a core on a loaded
  machine): ``archive`` (MCAP writes — one in 8 timed, `TimedArchive` — + durable flushes), ``pipeline`` (the hand-off's batches,
  store included), ``store`` (segment-store writes). Whatever else the process burns (Zenoh's threads, decode, validation,
  dedupe, acks) is its CPU time minus these: ``busride run`` reports both, the reader subtracts.
* **Segment exit → map latency**: when the aggregates of a batch of passes are committed (from then on
  the map queryable and ``busride map`` show them), ``now − t_exit`` of each pass goes into a
  cumulative histogram of 0.1 s bins up to 120 s (the last bin holds everything later). Event time
  is the buses' clock, so this is only meaningful with synchronised clocks (NTP/GPS; the simulator
  and the benchmark use the wall clock). A histogram, not a list: fixed size, and two snapshots
  subtract into the histogram of the window between them (`latency_percentile`).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any, Iterable

BIN_S = 0.1
N_BINS = 1200  # 0 … 120 s; the last bin also holds everything later


class StageTimes:
    """Cumulative busy seconds per stage and the map-latency histogram (thread-safe updates)."""

    def __init__(self) -> None:
        self.busy_s: dict[str, float] = {"archive": 0.0, "pipeline": 0.0, "store": 0.0}
        self.latency_hist = [0] * N_BINS
        self.latency_n = 0
        self._lock = threading.Lock()

    def add(self, stage: str, seconds: float) -> None:
        with self._lock:
            self.busy_s[stage] += seconds

    def add_latencies(self, values: Iterable[float]) -> None:
        with self._lock:
            for v in values:
                k = min(N_BINS - 1, max(0, int(v / BIN_S))) if math.isfinite(v) else N_BINS - 1
                self.latency_hist[k] += 1
                self.latency_n += 1

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {"busy_s": {k: round(v, 6) for k, v in self.busy_s.items()}, "map_latency_n": self.latency_n,
                    "map_latency_bin_s": BIN_S, "map_latency_hist": list(self.latency_hist)}


def latency_percentile(hist: list[int], q: float, bin_s: float = BIN_S) -> float:
    """The ``q``-th percentile (0–100) of a latency histogram, linear within its bin; NaN if empty."""
    n = sum(hist)
    if n == 0:
        return math.nan
    target = q / 100.0 * n
    acc = 0
    for k, c in enumerate(hist):
        if c and acc + c >= target:
            return (k + (target - acc) / c) * bin_s
        acc += c
    return len(hist) * bin_s


class TimedArchive:
    """An `ArchiveWriter` whose writes and durable flushes count as ``archive`` busy time.

    Writes are timed one in ``WRITE_SAMPLE`` (that one counted ``WRITE_SAMPLE`` times): a write is
    ≈ 10–15 µs and two ``thread_time`` reads plus the lock cost ≈ 3 µs, a fifth of the write, on
    every message. Every write does the same work (the occasional chunk close with its compression
    falls on any call), so the sample is unbiased; durable flushes are all timed."""

    WRITE_SAMPLE = 8

    def __init__(self, archive: Any, times: StageTimes) -> None:
        self._a, self._times = archive, times
        self._writes = 0

    def write(self, *a: Any, **kw: Any) -> Any:
        self._writes += 1
        if self._writes % self.WRITE_SAMPLE:
            return self._a.write(*a, **kw)
        t = time.thread_time()
        try:
            return self._a.write(*a, **kw)
        finally:
            self._times.add("archive", self.WRITE_SAMPLE * (time.thread_time() - t))

    def flush_durable(self) -> int:
        t = time.thread_time()
        try:
            return int(self._a.flush_durable())
        finally:
            self._times.add("archive", time.thread_time() - t)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._a, name)


class TimedStore:
    """A segment store whose writes count as ``store`` busy time and whose aggregate commits record
    the map latency of the passes written since the previous commit (the stage and the aggregator
    both write passes, then the touched aggregates)."""

    def __init__(self, store: Any, times: StageTimes) -> None:
        self._s, self._times = store, times
        self._pending: list[float] = []

    def upsert_passes(self, passes: Any) -> Any:
        passes = list(passes)
        t = time.thread_time()
        try:
            out = self._s.upsert_passes(passes)
        finally:
            self._times.add("store", time.thread_time() - t)
        self._pending.extend(float(p.t_exit_s) for p in passes)
        return out

    def upsert_aggregates(self, recs: Any) -> Any:
        t = time.thread_time()
        try:
            out = self._s.upsert_aggregates(recs)
        finally:
            self._times.add("store", time.thread_time() - t)
        self._commit_latency()
        return out

    def record_passes(self, passes: Any, summarize: Any) -> Any:
        """The shared (PostgreSQL) path: passes and aggregates in one transaction."""
        passes = list(passes)
        t = time.thread_time()
        try:
            out = self._s.record_passes(passes, summarize)
        finally:
            self._times.add("store", time.thread_time() - t)
        self._pending.extend(float(p.t_exit_s) for p in passes)
        self._commit_latency()
        return out

    def _commit_latency(self) -> None:
        now = time.time()
        self._times.add_latencies(now - te for te in self._pending)
        self._pending.clear()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._s, name)

    def __enter__(self) -> Any:
        return self

    def __exit__(self, *exc: Any) -> None:
        self._s.close()
