"""How close the map is to the simulator's ground truth: per-segment IRI error, rank correlation,
class agreement, interval coverage. Used by `busride demo` and `busride accuracy`; works on any store
+ truth folder.

Every estimator is scored like for like (`estimator_comparison`, docs/estimators.md §Accuracy): the
same segments and the same passes in every row — the pipeline's usable passes that every row can
read — so that a row's figure differs from another's only by the estimator. The map as stored
(`map_report`: its segments' IRI over all their usable passes) follows for reference.

Only segments the map reports as *measured* and whose true IRI is known are compared; the report
says how many that is. *Measured* is the one definition of the exports (`pipeline.passes.exports`):
at least ``min_passes`` usable passes, ``min_passes`` being the store's own (the aggregates carry
it: the demo's and `[aggregator] min_passes`, default 3), so the demo summary, this report and
priorities.csv count the same segments. *Seen*: at least one pass (the re-estimated rows keep only
the segments with enough passes their table can read: there seen = measured).
"""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Collection

import numpy as np
from scipy import stats

from busride.core.output import restore_cell
from busride.pipeline.science.calibration import PAPER_TABLE8, CalibrationTable
from busride.pipeline.science.ride_quality import lta_class


@dataclass
class AccuracyReport:
    calibration: str
    segments_truth: int
    segments_seen: int                   # segments with at least one pass in this row's map
    segments_measured: int               # … with at least min_passes of them (the map's "measured")
    segments_compared: int               # measured and with a known true IRI
    min_passes: int
    median_abs_rel_error: float          # median over segments of |IRI_map − IRI_true| / IRI_true
    p90_abs_rel_error: float
    median_rel_bias: float               # median of (IRI_map − IRI_true) / IRI_true (sign = over/under)
    spearman_rho: float                  # rank correlation of map vs truth IRI (worst-first ranking quality)
    lta_class_agreement: float           # fraction of segments in the same LTA class
    rows: list[dict[str, Any]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("rows")
        return d


def _num(v: Any) -> float:
    """Stored properties are JSON: a missing estimate is null there."""
    return float("nan") if v is None else float(v)


def read_truth_segments(truth_dir: str | Path) -> dict[str, float]:
    """segment id → true IRI (m/km) from the simulator's ``segments.csv``."""
    out: dict[str, float] = {}
    with open(Path(truth_dir) / "segments.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            v = float(row["iri_m_per_km"])
            if math.isfinite(v):
                out[restore_cell(row["segment_id"])] = v
    return out


def compare(mapped: dict[str, dict[str, Any]], truth: dict[str, float], *, calibration: str, min_passes: int) -> AccuracyReport:
    """``mapped``: segment id → aggregate properties (``iri_m_per_km``, ``passes``, ``measured``)."""
    def measured(p: dict[str, Any]) -> bool:
        return (p.get("passes") or 0) >= min_passes and math.isfinite(_num(p.get("iri_m_per_km")))

    rows = []
    n_seen = sum(1 for p in mapped.values() if (p.get("passes_total", p.get("passes")) or 0) > 0)
    n_measured = sum(1 for p in mapped.values() if measured(p))
    for sid in sorted(set(mapped) & set(truth)):
        p = mapped[sid]
        est = _num(p.get("iri_m_per_km"))
        if not measured(p):
            continue
        true = truth[sid]
        rows.append({"segment_id": sid, "passes": int(p["passes"]), "iri_true_m_per_km": true, "iri_map_m_per_km": est,
                     "rel_error": (est - true) / true, "lta_true": lta_class(true), "lta_map": lta_class(est)})
    n = len(rows)
    rel = np.array([r["rel_error"] for r in rows])
    nan = float("nan")
    rho = nan
    if n >= 3:
        rho = float(stats.spearmanr([r["iri_true_m_per_km"] for r in rows], [r["iri_map_m_per_km"] for r in rows]).statistic)
    return AccuracyReport(
        calibration=calibration, segments_truth=len(truth), segments_seen=n_seen, segments_measured=n_measured,
        segments_compared=n,
        min_passes=min_passes,
        median_abs_rel_error=float(np.median(np.abs(rel))) if n else nan,
        p90_abs_rel_error=float(np.percentile(np.abs(rel), 90)) if n else nan,
        median_rel_bias=float(np.median(rel)) if n else nan,
        spearman_rho=rho,
        lta_class_agreement=float(np.mean([r["lta_true"] == r["lta_map"] for r in rows])) if n else nan,
        rows=rows,
    )


def store_min_passes(store: Any) -> int:
    """The min_passes the store's aggregates were finalised with: the map's definition of measured."""
    from busride.pipeline.passes.exports import segment_counts
    return segment_counts(store)["min_passes"]


# ---- every estimator, like for like ---------------------------------------------------------------
#: The rows of the like-for-like comparison (accuracy.json "estimators"), in report order.
ESTIMATOR_ROWS = ("reconstruction", "ratio_model", "ratio_table8", "oracle_true_bri")
ROW_MEANING = {
    "reconstruction": "profile reconstruction + golden car (stored per pass)",
    "ratio_model": "ratio BRI / b1(v), the map's table",
    "ratio_table8": "ratio BRI / b1(v), paper Table 8",
    "oracle_true_bri": "true BRI of the same passes, the map's table",
}
LONG_M = 80.0          # segment length strata: < 80 m and ≥ 80 m
MANY_PASSES = 5        # passes strata: fewer than 5 and at least 5


def read_truth_passes(truth_dir: str | Path) -> dict[tuple[str, str], list[dict[str, float]]]:
    """(bus, segment) → the simulator's passes (times in s, true BRI, true speed and its sd)."""
    out: dict[tuple[str, str], list[dict[str, float]]] = {}
    with open(Path(truth_dir) / "passes.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            out.setdefault((restore_cell(r["bus_id"]), restore_cell(r["segment_id"])), []).append({
                "t0": int(r["t_enter_ns"]) / 1e9, "t1": int(r["t_exit_ns"]) / 1e9, "bri": float(r["bri_m_s2"]),
                "speed_kmh": float(r["speed_kmh"]), "speed_sd_kmh": float(r.get("speed_sd_kmh") or 0.0)})
    return out


def _match(p: Any, truth: dict[tuple[str, str], list[dict[str, float]]]) -> dict[str, float] | None:
    """The simulator's pass of the same bus over the same segment that overlaps this one most (at
    least half of either's duration): the crossing times differ by the matcher's error."""
    best, best_ov = None, 0.0
    a0, a1 = p.t_enter_s, p.t_exit_s
    for tp in truth.get((p.bus_id, p.segment_id), ()):
        ov = min(a1, tp["t1"]) - max(a0, tp["t0"])
        if ov > best_ov and ov >= 0.5 * min(a1 - a0, tp["t1"] - tp["t0"]):
            best, best_ov = tp, ov
    return best


def _store_gains(store: Any) -> dict[str, Any]:
    """bus → its fleet gain (`pipeline.passes.aggregate.BusGain`) from the store's per-bus table;
    empty for a store without one (every gain 1)."""
    from busride.pipeline.passes.fleet import bus_gain
    return {b.bus_id: bus_gain(b) for b in store.buses()} if hasattr(store, "buses") else {}


def _stats(rows: list[dict[str, Any]], name: str) -> dict[str, Any]:
    """median / p90 |error|, bias, Spearman ρ, LTA class agreement and 90 % interval coverage."""
    nan = float("nan")
    n = len(rows)
    if n == 0:
        return {"segments": 0, "median_abs_err": nan, "p90_abs_err": nan, "bias": nan, "spearman_rho": nan,
                "lta_class_agreement": nan, "interval_coverage_90": nan}
    true = np.array([r["iri_true_m_per_km"] for r in rows])
    est = np.array([r[name]["iri_m_per_km"] for r in rows])
    lo = np.array([r[name]["lo90"] for r in rows])
    hi = np.array([r[name]["hi90"] for r in rows])
    rel = est / true - 1
    rho = float(stats.spearmanr(true, est).statistic) if n >= 3 else nan
    return {"segments": n, "median_abs_err": float(np.median(np.abs(rel))),
            "p90_abs_err": float(np.percentile(np.abs(rel), 90)), "bias": float(np.median(rel)), "spearman_rho": rho,
            "lta_class_agreement": float(np.mean([lta_class(t) == lta_class(e) for t, e in zip(true, est)])),
            "interval_coverage_90": float(np.mean((lo <= true) & (true <= hi)))}


def estimator_comparison(store: Any, truth_dir: str | Path, table: CalibrationTable | None, *,
                         min_passes: int | None = None, exclude: Collection[str] = ()) -> dict[str, Any]:
    """Every estimator on the same segments and the same passes (accuracy.json).

    The passes: the store's usable passes that every row can read — a finite reconstruction IRI
    and a matching simulator pass (for the oracle's true BRI). The segments: measured (≥
    ``min_passes`` such passes; default the store's min_passes) with a known true IRI. Per row
    and segment: the median over those passes and the 90 % interval of
    `pipeline.passes.aggregate.segment_interval` (the map's own rule, for the segment's length; no
    calibration SE term: a model table of no stated SE). Every row that reads the bus's sensor (BRI,
    the ratio, the reconstruction) has the bus's fleet gain of the store divided out, as the map
    divides it (docs/calibration.md §Fleet cross-calibration), and its interval carries the gains' SE
    as the map's does (the pass-share-weighted mean of the buses' `gain_se_rel`); the oracle reads no
    sensor. ``ratio_model`` is the stored
    ratio IRI (the table the pipeline used), or ``table`` re-applied when given; the oracle maps
    the simulator's true BRI at its true speed through ``table``, or without one through the b1
    each stored pass implies (BRI / ratio IRI, at the pipeline's speed). ``exclude``: segments not
    compared (a profiler survey the fleet gains are anchored to: the reference, not a result)."""
    from busride.pipeline.passes.aggregate import segment_interval
    from busride.pipeline.science.estimators import PassSignal, RatioEstimator

    truth_iri = read_truth_segments(truth_dir)
    truth_passes = read_truth_passes(truth_dir)
    if min_passes is None:
        min_passes = store_min_passes(store)
    lengths = {s.segment_id: float(s.length_m) for s in store.segments()}
    paper, model = RatioEstimator(PAPER_TABLE8), RatioEstimator(table) if table is not None else None
    usable = store.passes(usable_only=True)
    gains = _store_gains(store)
    excluded = {"no_reconstruction": 0, "no_truth_pass": 0}
    per_seg: dict[str, dict[str, list[tuple[float, float]]]] = {}
    gain_se: dict[str, list[float]] = {}      # per segment, each pass's bus's gain SE (relative)
    for p in usable:
        if not math.isfinite(p.iri_reconstruction_m_per_km):
            excluded["no_reconstruction"] += 1
            continue
        tp = _match(p, truth_passes)
        if tp is None:
            excluded["no_truth_pass"] += 1
            continue
        # the bus's sensor gain divided out, as the map does (linear in gain: BRI, ratio, reconstruction)
        g = float(gains[p.bus_id].at(np.array([p.t_enter_ns]))[0]) if p.bus_id in gains else 1.0
        sig = PassSignal(p.bri_m_s2 / g, p.speed_kmh, p.speed_sd_kmh)
        ratio = model.estimate(sig) if model is not None else (p.iri_ratio_m_per_km / g, p.iri_ratio_sigma / g)
        if model is not None:
            oracle = model.estimate(PassSignal(tp["bri"], tp["speed_kmh"], tp["speed_sd_kmh"]))
        else:   # the b1 the stored pass was read with, applied to the true BRI
            k = p.iri_ratio_m_per_km / p.bri_m_s2 if p.bri_m_s2 > 0 else float("nan")
            oracle = (tp["bri"] * k, tp["bri"] * k * p.iri_ratio_sigma / p.iri_ratio_m_per_km)
        vals = {"reconstruction": (p.iri_reconstruction_m_per_km / g, p.iri_reconstruction_sigma / g), "ratio_model": tuple(ratio),
                "ratio_table8": tuple(paper.estimate(sig)), "oracle_true_bri": tuple(oracle)}
        if not all(math.isfinite(v[0]) for v in vals.values()):
            excluded.setdefault("ratio_not_finite", 0)
            excluded["ratio_not_finite"] += 1
            continue
        seg = per_seg.setdefault(p.segment_id, {name: [] for name in ESTIMATOR_ROWS})
        for name, v in vals.items():
            seg[name].append((float(v[0]), float(v[1])))
        gain_se.setdefault(p.segment_id, []).append(float(gains[p.bus_id].gain_se_rel) if p.bus_id in gains else 0.0)
    rows = []
    for sid in sorted(per_seg):
        n = len(per_seg[sid]["reconstruction"])
        if n < min_passes or sid not in truth_iri or sid in exclude:
            continue
        row: dict[str, Any] = {"segment_id": sid, "passes": n, "length_m": lengths.get(sid, float("nan")),
                               "iri_true_m_per_km": truth_iri[sid]}
        se_gain = float(np.mean(gain_se[sid]))    # linear, as the map's (aggregate.finalize)
        for name in ESTIMATOR_ROWS:
            v = np.array(per_seg[sid][name])
            med, lo, hi, _ = segment_interval(v[:, 0], v[:, 1], "reconstruction" if name == "reconstruction" else "ratio",
                                              length_m=row["length_m"],
                                              shared_rel=0.0 if name == "oracle_true_bri" else se_gain)
            row[name] = {"iri_m_per_km": med, "lo90": lo, "hi90": hi}
        rows.append(row)
    strata = {
        f"length_lt_{LONG_M:g}m": [r for r in rows if r["length_m"] < LONG_M],
        f"length_ge_{LONG_M:g}m": [r for r in rows if r["length_m"] >= LONG_M],
        f"passes_lt_{MANY_PASSES}": [r for r in rows if r["passes"] < MANY_PASSES],
        f"passes_ge_{MANY_PASSES}": [r for r in rows if r["passes"] >= MANY_PASSES],
        f"length_ge_{LONG_M:g}m_passes_ge_{MANY_PASSES}": [r for r in rows if r["length_m"] >= LONG_M
                                                          and r["passes"] >= MANY_PASSES],
    }
    return {
        "segments_compared": len(rows),
        "estimators": {name: _stats(rows, name) for name in ESTIMATOR_ROWS},
        "strata": {k: {"segments": len(v), "estimators": {name: _stats(v, name) for name in ESTIMATOR_ROWS}}
                   for k, v in strata.items()},
        "min_passes": min_passes,
        "passes_compared": sum(r["passes"] for r in rows),
        "usable_passes": len(usable),
        "passes_left_out": excluded,
        "oracle_table": "the given table" if table is not None else "the b1 each stored pass implies",
        "segments": rows,
        "segments_surveyed_excluded": len(set(exclude) & set(per_seg)),
    }


def _stratum_label(key: str) -> str:
    """``length_ge_80m_passes_ge_5`` → ``length ≥ 80 m, passes ≥ 5``."""
    out = key.replace("_passes", ", passes").replace("_lt_", " < ").replace("_ge_", " ≥ ")
    return out.replace("0m", "0 m")


def format_comparison(cmp: dict[str, Any], map_report: AccuracyReport | None = None) -> str:
    """accuracy.txt: the like-for-like table, its strata, and the map as stored (for reference)."""
    left = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in cmp["passes_left_out"].items() if v) or "none"
    lines = [f"IRI estimators vs the simulator's ground truth, like for like: {cmp['segments_compared']} segments "
             f"(≥ {cmp['min_passes']} usable passes, true IRI known), the same {cmp['passes_compared']} passes in every row",
             f"(usable passes with a reconstruction and a matching simulator pass; left out of {cmp['usable_passes']} "
             f"usable: {left}). Errors relative to the true IRI; cover90 = share of segments whose 90 % interval holds it."
             + (f" {cmp['segments_surveyed_excluded']} surveyed segments (the fleet gains' reference) are not compared."
                if cmp.get("segments_surveyed_excluded") else ""),
             "",
             f"{'estimator':<17} {'segments':>8} {'median|err|':>11} {'p90|err|':>9} {'bias':>7} {'spearman':>8} "
             f"{'LTA agree':>9} {'cover90':>7}  what"]
    for name in ESTIMATOR_ROWS:
        s = cmp["estimators"][name]
        lines.append(f"{name:<17} {s['segments']:>8d} {s['median_abs_err']:>10.1%} {s['p90_abs_err']:>9.1%} "
                     f"{s['bias']:>+7.1%} {s['spearman_rho']:>8.3f} {s['lta_class_agreement']:>9.1%} "
                     f"{s['interval_coverage_90']:>7.2f}  {ROW_MEANING[name]}")
    lines += ["", "Strata: median|err| / p90|err| / cover90", "",
              f"{'stratum':<30} {'segs':>4}  " + "  ".join(f"{n:<21}" for n in ESTIMATOR_ROWS)]
    for key, st in cmp["strata"].items():
        cells = []
        for name in ESTIMATOR_ROWS:
            s = st["estimators"][name]
            cells.append(f"{s['median_abs_err']:>5.1%} / {s['p90_abs_err']:>5.1%} / {s['interval_coverage_90']:.2f}"
                         if st["segments"] else f"{'–':<21}")
        lines.append(f"{_stratum_label(key):<30} {st['segments']:>4}  " + "  ".join(f"{c:<21}" for c in cells))
    if map_report is not None:
        r = map_report
        lines += ["", f"The map as stored (all {r.segments_measured} measured of {r.segments_seen} seen; "
                      f"{r.segments_compared} with a known true IRI; its estimator's median over all usable passes): "
                      f"median|err| {r.median_abs_rel_error:.1%}, p90 {r.p90_abs_rel_error:.1%}, bias {r.median_rel_bias:+.1%}, "
                      f"spearman {r.spearman_rho:.3f}, LTA agree {r.lta_class_agreement:.1%}"]
    return "\n".join(lines) + "\n"


def comparison_json(cmp: dict[str, Any], map_report: AccuracyReport | None = None) -> dict[str, Any]:
    """accuracy.json: ``segments_compared`` and ``estimators`` (the issue's contract: fractions),
    the strata, what was left out, the per-segment rows, and ``map``: the map as stored."""
    out = dict(cmp)
    if map_report is not None:
        out["map"] = map_report.summary()
    return out


def map_report(store: Any, truth_dir: str | Path, *, label: str = "the map (as stored)",
               min_passes: int | None = None, exclude: Collection[str] = ()) -> AccuracyReport:
    """The map's own figures: its segments' stored IRI (all their usable passes) against the truth
    (``exclude``: segments left out, as in `estimator_comparison`)."""
    if min_passes is None:
        min_passes = store_min_passes(store)
    mapped = {a.segment_id: a.properties for a in store.aggregates() if a.segment_id not in exclude}
    return compare(mapped, read_truth_segments(truth_dir), calibration=label, min_passes=min_passes)


def accuracy_outputs(store: Any, truth_dir: str | Path, table: CalibrationTable | None, *,
                     min_passes: int | None = None,
                     exclude: Collection[str] = ()) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """(accuracy.txt, accuracy.json, the comparison): what `busride demo` writes and `busride accuracy` prints."""
    cmp = estimator_comparison(store, truth_dir, table, min_passes=min_passes, exclude=exclude)
    rep = map_report(store, truth_dir, min_passes=min_passes, exclude=exclude)
    return format_comparison(cmp, rep), comparison_json(cmp, rep), cmp
