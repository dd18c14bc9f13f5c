"""The fleet cross-calibration against the simulator's ground truth (issue 15's goal): per-bus gains
against ``truth/buses.csv`` (``gain``, ``drift_at_s``, ``drift_factor``: empty drift fields for a steady
bus) and the drift alarms against the drifting buses.

Gains are relative: the fleet's median bus is the anchor (docs/calibration.md), the simulator's gains
are absolute. So each estimate is divided by its bus's true gain *now* (× drift_factor after a
drift), and the ratios are normalised by their median over the steady buses: what remains is the
error of the relative calibration, which is what corrects the map. A truth folder without a
``gain`` column (a simulator run without gain spread) gives no report.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np


def _num(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else float("nan")
    except ValueError:
        return float("nan")


def fleet_report(store: Any, truth_dir: str | Path) -> dict[str, Any] | None:
    path = Path(truth_dir) / "buses.csv"
    if not path.is_file():
        return None
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    if not rows or "gain" not in rows[0]:
        return None
    truth = {r["bus_id"]: r for r in rows}
    drifting = {b for b, r in truth.items() if math.isfinite(_num(r.get("drift_at_s")))}
    est = {b.bus_id: b for b in store.buses()}
    ratio: dict[str, float] = {}
    for b, r in truth.items():
        e = est.get(b)
        g = _num(r["gain"]) * (_num(r.get("drift_factor")) if b in drifting else 1.0)
        if e is None or "few_shared_segments" in e.health or not (g > 0):
            continue
        ratio[b] = e.gain / g
    steady = [ratio[b] for b in ratio if b not in drifting]
    anchor = float(np.median(steady)) if steady else 1.0
    err = {b: v / anchor - 1 for b, v in ratio.items()}
    steady_err = np.abs([err[b] for b in err if b not in drifting])
    alarmed = {b for b, e in est.items() if e.drift_alarm}
    # gains are identified only within a group of buses linked through shared segments (each group
    # anchored to its own median bus, `isolated_group`): the like-for-like figure normalises per group
    group = bus_groups(store)
    per_group: dict[str, float] = {}
    for k in set(group.values()):
        members = [b for b in ratio if group.get(b) == k and b not in drifting]
        if len(members) >= 2:
            a = float(np.median([ratio[b] for b in members]))
            per_group.update({b: abs(ratio[b] / a - 1) for b in members})
    grouped = np.array(list(per_group.values()))
    return {"buses_compared": len(err), "steady_median_abs_err": float(np.median(steady_err)) if steady_err.size else None,
            "steady_worst_abs_err": float(steady_err.max()) if steady_err.size else None,
            "drifting": sorted(drifting), "alarmed": sorted(alarmed), "detected": sorted(alarmed & drifting),
            "missed": sorted(drifting - alarmed), "false_alarms": sorted(alarmed - drifting),
            "drifting_err": {b: err[b] for b in sorted(drifting) if b in err},
            "groups": len(set(group.values())),
            "steady_median_abs_err_per_group": float(np.median(grouped)) if grouped.size else None,
            "steady_worst_abs_err_per_group": float(grouped.max()) if grouped.size else None}


def bus_groups(store: Any) -> dict[str, int]:
    """bus → its group of buses linked through shared segments (0 = the largest), as the fit sees it."""
    from busride.pipeline.science.fleet_gains import fit_fleet_gains

    ps = [p for p in store.passes() if not p.flags and p.iri_m_per_km > 0 and math.isfinite(p.iri_m_per_km)]
    if not ps:
        return {}
    fit = fit_fleet_gains([p.bus_id for p in ps], [p.segment_id for p in ps], np.log([p.iri_m_per_km for p in ps]),
                          bootstrap=0)
    return {b: int(g) for b, g in zip(fit.bus_ids, fit.group)}


def format_fleet_report(r: dict[str, Any]) -> str:
    def pct(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.1f} %"
    return (f"Fleet gains vs simulator truth ({r['buses_compared']} buses with an estimated gain): steady buses median "
            f"|error| {pct(r['steady_median_abs_err'])}, worst {pct(r['steady_worst_abs_err'])} "
            f"(within each of the {r.get('groups', 1)} linked group(s): {pct(r.get('steady_median_abs_err_per_group'))}, "
            f"worst {pct(r.get('steady_worst_abs_err_per_group'))}); drift: "
            f"{len(r['detected'])} of {len(r['drifting'])} drifting bus(es) alarmed"
            f"{' (missed: ' + ', '.join(r['missed']) + ')' if r['missed'] else ''}, "
            f"{len(r['false_alarms'])} false alarm(s){' (' + ', '.join(r['false_alarms']) + ')' if r['false_alarms'] else ''}")
