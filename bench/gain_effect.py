"""What the sensor gains cost the map (issue 15's goal): the realistic demo run twice with the same
seed — once as is (gains ±10 %, one bus drifting +30 %, the fleet cross-calibration applied) and once
without gain errors (``--sensor-gain-spread 0 --drift none``) — and the map's median |IRI error| on
the segments ≥ 80 m with ≥ 5 usable passes (and a known true IRI) of each, and their difference in
percentage points. Goal: the difference ≤ 0.5 points.

    python bench/gain_effect.py [--seed 1] [--buses 16] [--duration S] [--survey-segments N] [--out DIR] [--json FILE]
    python bench/gain_effect.py --reuse DIR [--refit]     # score two runs already in DIR/{gains,no_gains}

The two demos run one after the other (``busride demo`` as a real process each, ≈ 5–10 min each on a
loaded 2-core machine). ``--reuse`` scores existing runs; ``--refit`` first re-runs the fleet
cross-calibration on a copy of each store (``calibrate_fleet``: the gains and the map recomputed
with the code of this tree, e.g. after changing the estimator, without simulating again).

Also the fleet gains against the truth, two ways: against the simulator's sensor gain (what
``busride demo`` reports as ``fleet_vs_truth``) and against the sensor gain × the bus's own reading
without gain errors (its gain in the second run: same seed, same buses, exact sensors). The fleet
calibration sees what a bus reads relative to the fleet — its sensor *and* its own suspension and
seat (each realistic bus its own half-bus, ±5 %) — so the second is the estimator's own error.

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


def run_demo(out: Path, seed: int, buses: int, duration: float | None, no_gain_errors: bool,
             survey_segments: int = 0) -> float:
    """One realistic demo into ``out``; its wall time (s)."""
    cmd = _busride() + ["demo", "--scenario", "realistic", "--start", START, "--seed", str(seed),
                        "--buses", str(buses), "--out", str(out), "--no-progress", "--survey-segments", str(survey_segments)]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    if no_gain_errors:
        cmd += ["--sensor-gain-spread", "0", "--drift", "none"]
    t0 = time.monotonic()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.monotonic() - t0


def surveyed(*runs: Path) -> set[str]:
    """The segments of the runs' profiler surveys (``survey.csv``, ``--survey-segments``): left out of
    both scores, so that the two runs are compared on the same segments."""
    from busride.core.csvinput import read_survey

    return set().union(*(read_survey(str(r / "survey.csv")) for r in runs if (r / "survey.csv").exists()))


def score(out: Path, refit: bool = False, exclude: set[str] = frozenset()) -> dict[str, Any]:
    """The map's median |IRI error| on segments ≥ 80 m with ≥ 5 usable passes (module doc), but
    ``exclude``. ``refit`` re-runs the calibration anchored to the run's own survey if it has one."""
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
            from busride.core.csvinput import read_survey
            own = read_survey(str(out / "survey.csv")) if (out / "survey.csv").exists() else None
            calibrate_fleet(st, Summarizer(store_min_passes(st)), reference=own)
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
        if sid not in truth or sid in exclude or iri is None or not np.isfinite(iri):
            continue
        if lengths.get(sid, 0.0) >= MIN_LENGTH_M and (p.get("passes") or 0) >= MIN_PASSES:
            rel.append(iri / truth[sid] - 1.0)
    r = np.abs(np.array(rel))
    return {"segments": int(r.size), "median_abs_err": float(np.median(r)) if r.size else float("nan"),
            "p90_abs_err": float(np.percentile(r, 90)) if r.size else float("nan"), "buses": buses}


def gain_errors(gains_run: Path, no_gains: dict[str, Any], with_g: dict[str, Any]) -> dict[str, Any]:
    """Steady buses' |gain error| (relative, anchored to their median) against the sensor gain and
    against the sensor gain × the bus's gain in the run without gain errors (module doc)."""
    import csv

    with open(gains_run / "truth" / "buses.csv", newline="") as fh:
        truth = {r["bus_id"]: r for r in csv.DictReader(fh)}
    from busride.app.fleet_accuracy import bus_groups
    from busride.storage.segments import open_store

    st = open_store(str(gains_run / "segments.sqlite"))
    group = bus_groups(st)          # gains are identified within a linked group only (docs/calibration.md)
    st.close()
    est = {b["bus_id"]: b["gain"] for b in with_g["buses"]}
    own = {b["bus_id"]: b["gain"] for b in no_gains["buses"]}
    steady = sorted(b for b, r in truth.items() if not r["drift_at_s"] and b in est and b in own)
    out: dict[str, Any] = {"buses": len(steady), "groups": len(set(group.values()))}
    for name, ref in (("vs_sensor_gain", {b: float(truth[b]["gain"]) for b in steady}),
                      ("vs_sensor_gain_times_own_reading", {b: float(truth[b]["gain"]) * own[b] for b in steady})):
        r = np.array([est[b] / ref[b] for b in steady])
        e = r / np.median(r) - 1 if r.size else r
        pg = {}
        for k in set(group.values()):
            members = [i for i, b in enumerate(steady) if group.get(b) == k]
            if len(members) >= 2:
                pg.update({steady[i]: float(r[i] / np.median(r[members]) - 1) for i in members})
        g = np.abs(np.array(list(pg.values())))
        out[name] = {"median_abs_err": float(np.median(np.abs(e))) if e.size else float("nan"),
                     "worst_abs_err": float(np.max(np.abs(e))) if e.size else float("nan"),
                     "per_bus": {b: float(v) for b, v in zip(steady, e)},
                     "median_abs_err_per_group": float(np.median(g)) if g.size else float("nan"),
                     "worst_abs_err_per_group": float(np.max(g)) if g.size else float("nan"), "per_bus_per_group": pg}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--buses", type=int, default=16)
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the realistic demo's)")
    ap.add_argument("--out", metavar="DIR", help="keep the two runs in DIR/gains and DIR/no_gains (default: a temporary folder)")
    ap.add_argument("--reuse", metavar="DIR", help="score the runs already in DIR/gains and DIR/no_gains")
    ap.add_argument("--refit", action="store_true", help="with --reuse: re-run the fleet cross-calibration first")
    ap.add_argument("--survey-segments", type=int, default=0, metavar="N",
                    help="both demos anchor their fleet gains to a simulated profiler survey of N segments per group "
                         "(busride demo --survey-segments); the segments of both surveys are left out of both scores")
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
            walls[name] = run_demo(base / name, a.seed, a.buses, a.duration, off, a.survey_segments)
    try:
        out = surveyed(base / "gains", base / "no_gains")
        with_g, without = score(base / "gains", a.refit, out), score(base / "no_gains", a.refit, out)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    diff = (with_g["median_abs_err"] - without["median_abs_err"]) * 100
    gains = gain_errors(base / "gains", without, with_g)
    body = {"seed": a.seed, "buses": a.buses, "min_length_m": MIN_LENGTH_M, "min_passes": MIN_PASSES,
            "with_gain_errors": with_g, "without_gain_errors": without, "difference_points": diff,
            "goal_points": 0.5, "met": bool(abs(diff) <= 0.5), "wall_s": walls, "refit": a.refit,
            "gain_errors": gains, "surveyed_segments_excluded": len(out)}
    print(f"map median |IRI error|, segments ≥ {MIN_LENGTH_M:g} m with ≥ {MIN_PASSES} passes: "
          f"with gain errors {with_g['median_abs_err']:.2%} ({with_g['segments']} segments), "
          f"without {without['median_abs_err']:.2%} ({without['segments']} segments); "
          f"difference {diff:+.2f} points (goal ≤ 0.5: {'met' if body['met'] else 'not met'})")
    for name, g in gains.items():
        if isinstance(g, dict):
            print(f"steady buses' gains {name.replace('_', ' ')}: median |error| {g['median_abs_err']:.2%}, "
                  f"worst {g['worst_abs_err']:.2%} ({gains['buses']} buses); within each of the {gains['groups']} "
                  f"linked groups: median {g['median_abs_err_per_group']:.2%}, worst {g['worst_abs_err_per_group']:.2%}")
    if a.json:
        text = json.dumps(body, indent=2)
        if a.json == "-":
            print(text)
        else:
            Path(a.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
