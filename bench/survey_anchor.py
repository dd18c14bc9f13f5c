"""Does a profiler survey anchor the fleet gains better than each group's median bus? Like for like.

On one realistic demo's store (``busride demo --scenario realistic --out DIR``), for each survey size
N (segments per group of buses) and each of ``--draws`` seeded surveys (`busride.app.profiler_survey`:
N segments ≥ 80 m per group, each surveyed IRI the truth × e^N(0, survey_se)): the fleet
cross-calibration on two copies of the store, one anchored to the median bus of each group and one
to the survey (`calibrate_fleet(reference=…)`), each scored with `busride accuracy`'s comparison on
the **same segments** — the surveyed ones left out of both — and the same passes. Printed per N: the
goal stratum's (≥ 80 m, ≥ 5 passes) reconstruction median / p90 |error|, bias and 90 % coverage,
with and without the survey, the mean over the draws.

    python bench/survey_anchor.py --demo DIR [--per-group 3 6] [--draws 5] [--survey-se 0.02] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

GOAL = "length_ge_80m_passes_ge_5"


def _score(store_path: Path, demo: Path, table: Any, survey: dict[str, float] | None, exclude: set[str],
           seed: int) -> dict[str, float]:
    from busride.app.accuracy import estimator_comparison, store_min_passes
    from busride.pipeline.passes.aggregate import Summarizer
    from busride.pipeline.passes.fleet import calibrate_fleet
    from busride.storage.segments import open_store

    with open_store(str(store_path)) as st:
        calibrate_fleet(st, Summarizer(store_min_passes(st), calibration={"default": table}), reference=survey, seed=seed)
        cmp = estimator_comparison(st, demo / "truth", table, exclude=exclude)
    e = cmp["strata"][GOAL]["estimators"]["reconstruction"]
    return {"segments": cmp["strata"][GOAL]["segments"], "median": e["median_abs_err"], "p90": e["p90_abs_err"],
            "bias": e["bias"], "cover90": e["interval_coverage_90"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demo", required=True, type=Path, help="a realistic demo's output folder")
    ap.add_argument("--per-group", type=int, nargs="+", default=[3, 6], metavar="N")
    ap.add_argument("--draws", type=int, default=5, metavar="K", help="seeded surveys per N (default: 5)")
    ap.add_argument("--survey-se", type=float, default=0.02, metavar="F")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    import logging
    logging.getLogger("busride").setLevel(logging.ERROR)   # the drift alarm's WARNING, once per fit

    from busride.app.fleet_accuracy import bus_groups
    from busride.app.profiler_survey import simulate_survey
    from busride.pipeline.science.calibration import load_calibration
    from busride.storage.segments import open_store

    table = load_calibration(str(a.demo / "calibration.json"))
    with open_store(str(a.demo / "segments.sqlite")) as st:
        groups = bus_groups(st)
    out: dict[str, Any] = {"demo": str(a.demo), "survey_se": a.survey_se, "groups": len(set(groups.values())), "runs": []}
    print(f"{a.demo}: {len(groups)} buses in {out['groups']} groups; goal stratum (≥ 80 m, ≥ 5 passes), reconstruction")
    print(f"{'N':>3} {'draw':>4} {'segs':>4}  {'median':>13} {'p90':>13} {'bias':>15} {'cover90':>11}   (median bus → survey)")
    with tempfile.TemporaryDirectory() as tmp:
        for n in a.per_group:
            for k in range(a.draws):
                with open_store(str(a.demo / "segments.sqlite")) as st:
                    survey = simulate_survey(st, a.demo / "truth", groups, n, seed=1000 * n + k, rel_se=a.survey_se)
                res = {}
                for name, ref in (("median_bus", None), ("survey", survey)):
                    copy = Path(tmp) / f"{name}.sqlite"
                    shutil.copy(a.demo / "segments.sqlite", copy)
                    res[name] = _score(copy, a.demo, table, ref, set(survey), seed=k)
                m, s = res["median_bus"], res["survey"]
                print(f"{n:>3} {k:>4} {m['segments']:>4}  {m['median']:>5.1%} → {s['median']:>5.1%} {m['p90']:>5.1%} → "
                      f"{s['p90']:>5.1%} {m['bias']:>+6.1%} → {s['bias']:>+6.1%} {m['cover90']:>4.2f} → {s['cover90']:>4.2f}")
                out["runs"].append({"per_group": n, "draw": k, "surveyed": len(survey), **{f"{x}_{y}": v for x, r in res.items()
                                                                                           for y, v in r.items()}})
            runs = [r for r in out["runs"] if r["per_group"] == n]
            mean = {key: float(np.mean([r[key] for r in runs])) for key in runs[0] if key not in ("per_group", "draw")}
            out.setdefault("mean", {})[str(n)] = mean
            print(f"{n:>3} mean      median {mean['median_bus_median']:.1%} → {mean['survey_median']:.1%}, p90 "
                  f"{mean['median_bus_p90']:.1%} → {mean['survey_p90']:.1%}, cover90 {mean['median_bus_cover90']:.2f} → "
                  f"{mean['survey_cover90']:.2f}")
    if a.json:
        a.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
