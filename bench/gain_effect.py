"""What the sensor gains cost the map (issue 15's goal): the realistic demo run twice with the same
seed — once as is (gains ±10 %, one bus drifting +30 %, the fleet cross-calibration applied) and once
without gain errors (``--sensor-gain-spread 0 --drift none``) — and the map's median |IRI error| on
the segments ≥ 80 m with ≥ 5 usable passes (and a known true IRI) of each, and their difference in
percentage points. Goal: the difference ≤ 0.5 points.

    python bench/gain_effect.py [--seed 1] [--buses 16] [--duration S] [--out DIR] [--json FILE]
    python bench/gain_effect.py --reuse DIR [--refit]     # score two runs already in DIR/{gains,no_gains}

The two demos run one after the other (``busride demo`` as a real process each, ≈ 5–10 min each on a
loaded 2-core machine). ``--reuse`` scores existing runs; ``--refit`` first re-runs the fleet
cross-calibration on a copy of each store (``calibrate_fleet``: the gains and the map recomputed
with the code of this tree, e.g. after changing the estimator, without simulating again).

The map's IRI per segment is the store's aggregate (what the map shows: the usable passes' median
with the per-bus gains applied); "passes" is the aggregate's usable pass count.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

MIN_LENGTH_M = 80.0
MIN_PASSES = 5
START = "2026-12-01T08:00:00Z"


def _busride() -> list[str]:
    exe = Path(sys.executable).with_name("busride")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "busride"]


def run_demo(out: Path, seed: int, buses: int, duration: float | None, no_gain_errors: bool) -> float:
    """One realistic demo into ``out``; its wall time (s)."""
    cmd = _busride() + ["demo", "--scenario", "realistic", "--start", START, "--seed", str(seed),
                        "--buses", str(buses), "--out", str(out), "--no-progress"]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    if no_gain_errors:
        cmd += ["--sensor-gain-spread", "0", "--drift", "none"]
    t0 = time.monotonic()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.monotonic() - t0


def score(out: Path, refit: bool = False) -> dict[str, Any]:
    """The map's median |IRI error| on segments ≥ 80 m with ≥ 5 usable passes (module doc)."""
    from busride.app.accuracy import read_truth_segments
    from busride.storage.segments import open_store

    truth = read_truth_segments(out / "truth")
    with tempfile.TemporaryDirectory() as tmp:
        db = out / "segments.sqlite"
        if refit:   # a copy: the run's own store stays as the demo wrote it
            from busride.pipeline.passes.aggregate import Summarizer
            from busride.pipeline.passes.fleet import calibrate_fleet
            from busride.app.accuracy import store_min_passes

            copy = Path(tmp) / "segments.sqlite"
            shutil.copy(db, copy)
            db = copy
            st = open_store(str(db))
            calibrate_fleet(st, Summarizer(store_min_passes(st)))
            st.close()
        st = open_store(str(db))
        lengths = {s.segment_id: float(s.length_m) for s in st.segments()}
        aggs = {a.segment_id: a.properties for a in st.aggregates()}
        buses = [{"bus_id": b.bus_id, "gain": b.gain, "drift_alarm": b.drift_alarm, "health": list(b.health)}
                 for b in st.buses()]
        st.close()
    rel = []
    for sid, p in aggs.items():
        iri = p.get("iri_m_per_km")
        if sid not in truth or iri is None or not np.isfinite(iri):
            continue
        if lengths.get(sid, 0.0) >= MIN_LENGTH_M and (p.get("passes") or 0) >= MIN_PASSES:
            rel.append(iri / truth[sid] - 1.0)
    r = np.abs(np.array(rel))
    return {"segments": int(r.size), "median_abs_err": float(np.median(r)) if r.size else float("nan"),
            "p90_abs_err": float(np.percentile(r, 90)) if r.size else float("nan"), "buses": buses}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--buses", type=int, default=16)
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the realistic demo's)")
    ap.add_argument("--out", metavar="DIR", help="keep the two runs in DIR/gains and DIR/no_gains (default: a temporary folder)")
    ap.add_argument("--reuse", metavar="DIR", help="score the runs already in DIR/gains and DIR/no_gains")
    ap.add_argument("--refit", action="store_true", help="with --reuse: re-run the fleet cross-calibration first")
    ap.add_argument("--json", metavar="FILE", help="write the figures as JSON ('-' = stdout)")
    a = ap.parse_args()
    tmp = None
    walls: dict[str, float] = {}
    if a.reuse:
        base = Path(a.reuse)
    else:
        base = Path(a.out) if a.out else Path(tmp := tempfile.mkdtemp(prefix="gain_effect-"))
        base.mkdir(parents=True, exist_ok=True)
        for name, off in (("gains", False), ("no_gains", True)):
            walls[name] = run_demo(base / name, a.seed, a.buses, a.duration, off)
    try:
        with_g, without = score(base / "gains", a.refit), score(base / "no_gains", a.refit)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    diff = (with_g["median_abs_err"] - without["median_abs_err"]) * 100
    body = {"seed": a.seed, "buses": a.buses, "min_length_m": MIN_LENGTH_M, "min_passes": MIN_PASSES,
            "with_gain_errors": with_g, "without_gain_errors": without, "difference_points": diff,
            "goal_points": 0.5, "met": bool(abs(diff) <= 0.5), "wall_s": walls, "refit": a.refit}
    print(f"map median |IRI error|, segments ≥ {MIN_LENGTH_M:g} m with ≥ {MIN_PASSES} passes: "
          f"with gain errors {with_g['median_abs_err']:.2%} ({with_g['segments']} segments), "
          f"without {without['median_abs_err']:.2%} ({without['segments']} segments); "
          f"difference {diff:+.2f} points (goal ≤ 0.5: {'met' if body['met'] else 'not met'})")
    if a.json:
        text = json.dumps(body, indent=2)
        if a.json == "-":
            print(text)
        else:
            Path(a.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
