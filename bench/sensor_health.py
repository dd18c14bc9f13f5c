"""Sensor-health flags on simulated buses: false alarms on healthy buses, detection of injected faults.

    PYTHONPATH=. python bench/sensor_health.py [--buses 16] [--duration 600] [--seeds 1 2 3]
        [--fault bus001:clip@4 …] [--city grid|demo] [--json FILE]

Runs the realistic scenario's simulator (its grid city; gains ±10 %, half-bus per bus, one drifting
bus) straight into `SensorHealth` (no Zenoh: the monitor sees exactly the records a stage gets),
and prints per bus the figures the flags are decided on, with the flags. The healthy buses' figures
set the thresholds (docs/calibration.md §Sensor health). ``--city demo`` drives the demo's city
(the Serangoon Gardens extract and its LTA routes) instead of the simulator's grid. Also printed:
the resonance ratio at **every periodic judgement** of a run (what a live `busride run` flags and
logs), the healthy buses' largest and the faulty buses' smallest.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from busride.edge.sim.faults import parse_fault
from busride.edge.sim.fleet import FleetSim, SimParams
from busride.edge.sim.scenario import apply_scenario
from busride.pipeline.passes.sensor_health import SensorHealth

FIELDS = ("jitter_samples_rms", "dropout_share", "clip_share", "resonance_ratio", "resonance_hz",
          "gps_gap_share", "gps_hdop_median", "gps_outlier_share")


def run(seed: int, buses: int, duration: float, faults: tuple, city: str = "grid") -> dict[str, dict]:
    params = apply_scenario(SimParams(n_buses=buses, duration_s=duration, seed=seed), "realistic")
    params = SimParams(**{**params.__dict__, "faults": tuple(parse_fault(f) for f in faults)})
    if city == "demo":
        from busride.app.demo import demo_routes, load_demo_network
        from busride.edge.sim.network import from_pipeline_network
        net = from_pipeline_network(load_demo_network())
        sim = FleetSim(net, demo_routes(net), params=params, time_scale=0.0)
    else:
        sim = FleetSim(params=params)
    mon = SensorHealth()
    live: dict[str, list[float]] = {}
    for rec in sim.records():
        mon.observe(rec)
        if mon.just_judged(rec.bus_id):   # a periodic judgement (every EVAL_EVERY records)
            r = mon.metrics(rec.bus_id)["resonance_ratio"]
            if np.isfinite(r):
                live.setdefault(rec.bus_id, []).append(float(r))
    mon.evaluate_all()
    return {b: {"metrics": mon.metrics(b), "flags": list(mon.flags(b)), "bytes": mon.nbytes(b),
                "live_resonance_max": max(live.get(b, [float("nan")])),
                "live_resonance_min": min(live.get(b, [float("nan")]))} for b in mon.bus_ids()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--buses", type=int, default=16)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--fault", action="append", default=[])
    ap.add_argument("--city", choices=("grid", "demo"), default="grid")
    ap.add_argument("--json", metavar="FILE")
    a = ap.parse_args()
    faulty = {f.split(":", 1)[0] for f in a.fault}
    out = {}
    for seed in a.seeds:
        res = run(seed, a.buses, a.duration, tuple(a.fault), a.city)
        out[seed] = res
        print(f"seed {seed}")
        print(f"{'bus':<8} " + " ".join(f"{k[:12]:>12}" for k in FIELDS) + "  bytes  flags")
        for b, r in res.items():
            m = r["metrics"]
            print(f"{b:<8} " + " ".join(f"{m[k]:>12.4g}" for k in FIELDS) + f"  {r['bytes']:>5}  "
                  f"{','.join(r['flags']) or '-'}{'  (faulty)' if b in faulty else ''}")
    healthy = [r for res in out.values() for b, r in res.items() if b not in faulty]
    fa = sum(1 for r in healthy if r["flags"])
    print(f"healthy buses flagged: {fa} of {len(healthy)}")
    for k in FIELDS:
        v = np.array([r["metrics"][k] for r in healthy], float)
        v = v[np.isfinite(v)]
        if v.size:
            print(f"  healthy {k:<20} median {np.median(v):.4g}  max {v.max():.4g}")
    hl = [r["live_resonance_max"] for r in healthy if np.isfinite(r["live_resonance_max"])]
    resonant = {f.split(":", 1)[0] for f in a.fault if ":resonance@" in f}
    fl = [r["live_resonance_min"] for res in out.values() for b, r in res.items()
          if b in resonant and np.isfinite(r["live_resonance_min"])]
    print(f"  live (every periodic judgement): healthy resonance_ratio max {max(hl) if hl else float('nan'):.3g}"
          + (f"; the resonance faults' smallest {min(fl):.3g}" if fl else ""))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=float)


if __name__ == "__main__":
    main()
