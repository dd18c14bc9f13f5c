"""Stage busy times and the segment-exit → map latency histogram (busride.app.stagetimes)."""

from __future__ import annotations

import math
import time

import numpy as np

from busride.app.stagetimes import BIN_S, N_BINS, StageTimes, TimedArchive, TimedStore, latency_percentile
from busride.storage.archive import ArchiveWriter
from busride.storage.segments import SegmentStore
from busride.storage.segments.model import PassRecord


def test_percentile_of_histogram_matches_numpy_within_a_bin() -> None:
    rng = np.random.default_rng(3)
    x = rng.gamma(3.0, 2.0, 5000)  # seconds, a long right tail
    t = StageTimes()
    t.add_latencies(x.tolist())
    hist = t.snapshot()["map_latency_hist"]
    assert sum(hist) == 5000
    for q in (50, 90, 99):
        assert abs(latency_percentile(hist, q) - np.percentile(x, q)) <= BIN_S


def test_histogram_edges_and_subtraction() -> None:
    t = StageTimes()
    t.add_latencies([-1.0, 0.05, 500.0, math.inf])
    a = t.snapshot()["map_latency_hist"]
    assert a[0] == 2 and a[N_BINS - 1] == 2  # negative clock skew in the first bin, late / non-finite in the last
    t.add_latencies([2.0] * 10)
    b = t.snapshot()["map_latency_hist"]
    window = [y - x for x, y in zip(a, b)]  # two snapshots subtract into the window between them
    assert sum(window) == 10 and abs(latency_percentile(window, 50) - 2.0) <= BIN_S
    assert math.isnan(latency_percentile([0] * N_BINS, 50))


def _pass(t_exit_s: float, bus: str) -> PassRecord:
    return PassRecord("s1", bus, int((t_exit_s - 10.0) * 1e9), int(t_exit_s * 1e9))


def test_timed_store_records_latency_at_the_aggregate_commit(tmp_path) -> None:
    t = StageTimes()
    st = TimedStore(SegmentStore(tmp_path / "s.sqlite"), t)
    now = time.time()
    try:
        st.upsert_passes([_pass(now - 3.0, "b1"), _pass(now - 7.0, "b2")])
        assert t.latency_n == 0  # written, not yet on the map: the aggregates are not committed
        st.upsert_aggregates([])
        hist = t.snapshot()["map_latency_hist"]
        assert t.latency_n == 2
        assert 2.9 <= latency_percentile(hist, 1) <= 3.3 and 6.9 <= latency_percentile(hist, 99) <= 7.3
        assert t.busy_s["store"] > 0
        st.upsert_aggregates([])
        assert t.latency_n == 2  # each pass counted once
        assert len(st.passes("s1")) == 2  # everything else goes to the store itself
    finally:
        st.close()


def test_timed_archive_writes_everything_and_estimates_its_cpu(tmp_path) -> None:
    times = StageTimes()
    a = ArchiveWriter(tmp_path)
    ta = TimedArchive(a, times)
    payload = np.random.default_rng(1).bytes(3000)
    n = 40 * TimedArchive.WRITE_SAMPLE
    c0 = time.thread_time()
    for k in range(n):
        ta.write("/f/b/accel", "s", "protobuf", b"x", "protobuf", payload, k + 1, k, k, {"bus": "b"})
    cpu = time.thread_time() - c0
    assert ta.written == n                         # every write reached the archive (sampling times, never skips)
    busy = times.snapshot()["busy_s"]["archive"]
    assert 0.0 < busy < 3.0 * cpu + 0.05           # an estimate from one write in WRITE_SAMPLE, scaled
    ta.flush_durable()
    assert times.snapshot()["busy_s"]["archive"] >= busy and a.durable == n
    a.close()
