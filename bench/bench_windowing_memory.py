"""Memory per bus held by the windowing at plateau (issue 13).

Drives `Windowing` through its public batched API, as the pipeline stage does: every second one
750 Hz block per bus (`add_accel_many`) and one GPS fix per bus (`add_gps`, so the retention
horizon follows the GPS stream), for longer than the retention window (default 300 s), then reports
the memory still held per bus: tracemalloc's traced bytes (numpy reports its buffers to it) and the
growth of the resident set, both divided by the number of buses.

Without crossings (the default) every bus keeps retain_s of samples: the bound for a bus the matcher
says nothing about (standing, off the network). ``--segment-s S`` gives each bus a crossing every S s
(a 100 m segment at 10 m/s: 10 s), handed over ``--decision-lag-s`` after its exit as the matcher
does (≈ 7 s: its fixed lag + the crossing tracker's positions): a moving bus, whose samples are kept
only from LEAD_MAX_S before the newest exit (the crossings come in time order).

    PYTHONPATH=. python bench/bench_windowing_memory.py [--buses 200] [--seconds 400] [--rate 750]
        [--segment-s 10 [--decision-lag-s 7]] [--no-tracemalloc] [--json FILE]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from busride.pipeline.matching.crossings import Crossing  # noqa: E402
from busride.pipeline.passes.windowing import Windowing  # noqa: E402


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def measure(buses: int, seconds: int, rate: float, retain_s: float, trace: bool = True, segment_s: float = 0.0,
            decision_lag_s: float = 7.0) -> dict[str, float]:
    rng = np.random.default_rng(0)
    n = int(rate)
    ids = [f"bus{i:05d}" for i in range(buses)]
    w = Windowing(retain_s=retain_s)
    t0 = 1_700_000_000.0
    gc.collect()
    rss0 = _rss_bytes()
    if trace:
        tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    start = time.perf_counter()
    k_next = 0   # crossings handed over so far (per bus, all buses alike)
    passes = 0
    for s in range(seconds):
        block = rng.normal(0.0, 0.5, (buses, n))
        w.add_accel_many(ids, np.full(buses, t0 + s), rate, block, seqs=[s + 1] * buses)
        for b in ids:
            w.add_gps(b, t0 + s + 0.5, 10.0, 1.0)
        del block
        while segment_s > 0 and (k_next + 1) * segment_s + decision_lag_s <= s + 1:
            ta, tb = t0 + k_next * segment_s, t0 + (k_next + 1) * segment_s
            passes += len(w.add_crossings([Crossing(b, f"s{k_next}", ta, tb, 0.05, 0.05, 10.0, 11, 1.0, True) for b in ids]))
            k_next += 1
        if segment_s > 0:
            passes += len(w.poll())
    elapsed = time.perf_counter() - start
    gc.collect()
    traced = tracemalloc.get_traced_memory()[0] - base if trace else float("nan")
    tracemalloc.stop()
    rss = _rss_bytes() - rss0
    return {"buses": buses, "seconds": seconds, "rate_hz": rate, "retain_s": retain_s,
            "traced_mb_per_bus": traced / buses / 1e6, "rss_mb_per_bus": rss / buses / 1e6,
            "chunks_per_bus": w.retained_chunks(ids[0]), "wall_s": elapsed, "segment_s": segment_s,
            "decision_lag_s": decision_lag_s, "passes": passes}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buses", type=int, default=200)
    ap.add_argument("--seconds", type=int, default=400)
    ap.add_argument("--rate", type=float, default=750.0)
    ap.add_argument("--retain-s", type=float, default=300.0)
    ap.add_argument("--segment-s", type=float, default=0.0, help="a crossing per bus every S s (0: none)")
    ap.add_argument("--decision-lag-s", type=float, default=7.0, help="crossings handed over this long after their exit")
    ap.add_argument("--no-tracemalloc", action="store_true", help="RSS only (tracemalloc's own tables inflate the RSS)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.seconds <= a.retain_s and a.segment_s <= 0:
        print(f"warning: {a.seconds} s is not past the {a.retain_s:g} s retention window: not a plateau", file=sys.stderr)
    r = measure(a.buses, a.seconds, a.rate, a.retain_s, trace=not a.no_tracemalloc, segment_s=a.segment_s,
                decision_lag_s=a.decision_lag_s)
    print(f"windowing memory, {r['buses']} buses × {r['seconds']} s of {r['rate_hz']:g} Hz blocks "
          f"(retain {r['retain_s']:g} s, {r['chunks_per_bus']} chunks kept per bus; "
          + (f"a crossing every {a.segment_s:g} s, handed over {a.decision_lag_s:g} s after its exit, {r['passes']} passes"
             if a.segment_s > 0 else "no crossings") + "): "
          f"tracemalloc {r['traced_mb_per_bus']:.3f} MB/bus, RSS growth {r['rss_mb_per_bus']:.3f} MB/bus "
          f"({r['wall_s']:.1f} s wall, tracemalloc {'off' if a.no_tracemalloc else 'on'})")
    if a.json:
        a.json.write_text(json.dumps(r, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
