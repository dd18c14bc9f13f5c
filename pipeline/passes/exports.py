"""Planner exports: the segments, the maintenance priorities and the passes of a segment store.

Rows only (formats: `pipeline.passes.export_formats`). Every column is named with its unit and
documented in `COLUMNS` (name, unit, meaning, precision): the data dictionary of docs/exports.md and
of the GeoPackage metadata is generated from it (`data_dictionary`), so the three never disagree.

One definition of *measured* for every output (`segment_counts`, `is_measured`): a segment is
**measured** when it has at least ``min_passes`` usable passes (the store's aggregates say so, with
the ``min_passes`` they were finalised with: `[aggregator] min_passes`, default 3), so it has an IRI
on the map; it is **seen** when at least one pass (usable or flagged) landed on it.

Priority score (docs/exports.md §Priority score), for a measured segment:

    score = excess × confidence × exposure × trend   (unit: m/km, a weighted IRI excess)

* excess     = max(0, IRI − threshold) m/km; threshold 3.5 m/km (LTA "marginal" starts there)
* confidence = clip(1 − (ci_high − ci_low) / (2·IRI), 0.1, 1)
* exposure   = log10(1 + passes_per_day × occupancy), occupancy 30 passengers/bus
* trend      = 1 + clip(12·trend_iri_per_month / IRI, 0, 1)
Unmeasured segments are not ranked: they are absent from the priorities (the segments export lists
them with their status).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any, Iterable

from busride.pipeline.passes.aggregate import DEFAULT_MIN_PASSES
from busride.pipeline.passes.changes import pass_series, segment_changes
from busride.pipeline.science.changepoint import DEFAULT_PARAMS, ChangeParams
from busride.storage.segments import PASS_COLUMNS, SegmentRecord, SegmentStoreProtocol

WHATS = ("segments", "priorities", "passes", "changes", "buses")
#: Class schemes: Table 9 ride-quality class (from BRI) and the Singapore LTA IRI class.
CLASS_SCHEMES = {"table9": "ride_quality_class", "lta": "lta_class"}
DEFAULT_CLASSES = "lta"


@dataclass(frozen=True)
class Column:
    name: str
    unit: str
    meaning: str
    digits: int | None = None   # decimals a number is rounded to (None: not rounded / not a number)


_C = Column
_SEG = [
    _C("segment_id", "", "stable id of the 100 m segment (`busride network build`)"),
    _C("road_name", "", "street name from the road source (OSM `name`/`ref`, GeoJSON `name`)"),
    _C("direction", "", "direction of travel on the segment: compass letter of its heading (N, NE, E, …)"),
    _C("chainage_from_m", "m", "distance along the road (way) where the segment starts", 1),
    _C("chainage_to_m", "m", "distance along the road where the segment ends", 1),
    _C("length_m", "m", "segment length", 1),
]
_CLASS_COLS = {
    "ride_quality_class": _C("ride_quality_class", "", "Table 9 ride-quality class of the median BRI: very good < 0.315, "
                             "good-fair < 0.63, mediocre < 0.9, poor ≥ 0.9 m/s² (`--classes table9`)"),
    "lta_class": _C("lta_class", "", "Singapore LTA class of the median IRI: good < 2.5, average < 3.5, marginal < 4.5, "
                    "poor < 6.0, bad ≥ 6.0 m/km (`--classes lta`)"),
}
_AGG = [
    _C("status", "", "`measured` (≥ min_passes usable passes: has an IRI), `seen` (passes, too few usable), "
       "`unseen` (no pass yet)"),
    _C("min_passes", "passes", "usable passes a segment needs to be measured (the store's setting)"),
    _C("passes_usable", "passes", "usable passes (no flag): the passes the statistics use"),
    _C("passes_total", "passes", "all passes, usable and flagged"),
    _C("buses", "buses", "distinct buses among the usable passes"),
    _C("iri_m_per_km", "m/km", "median IRI of the usable passes (empty unless measured)", 2),
    _C("iri_ci_low_m_per_km", "m/km", "lower end of the segment's 95 % interval: the passes' spread (distribution-free "
       "CI of the median; for fewer than 6 passes the minimum) combined with the errors its passes share — the "
       "estimator's per-segment error for its length, the calibration's b1 SE, the bus gains' SE (docs/calibration.md)", 2),
    _C("iri_ci_high_m_per_km", "m/km", "upper end of that interval (fewer than 6 passes: from the maximum)", 2),
    _C("bri_m_s2", "m/s²", "median BRI (ISO 2631-1 W_k-weighted RMS seat acceleration) of the usable passes", 3),
    _C("speed_kmh", "km/h", "median bus speed of the usable passes", 1),
    _C("trend_m_per_km_per_month", "m/km per month", "Theil–Sen trend of the IRI over time (≥ 5 passes over ≥ 1 day; "
       "negative = improving)", 3),
    _C("passes_per_day", "passes/day", "usable passes per day over the observed span (at least one day)", 2),
    _C("first_seen_utc", "ISO 8601 UTC", "first pass on the segment (bus clock, UTC)"),
    _C("last_seen_utc", "ISO 8601 UTC", "last pass on the segment"),
    _C("flag_counts", "passes", "flagged passes per flag, `flag:count` joined with `;` (why passes were not usable)"),
]
_PRIO = [
    _C("rank", "", "1 = fix first; measured segments only, by score, then IRI, then id"),
    _C("priority_score", "m/km", "excess × confidence × exposure × trend_factor: the IRI excess weighted by how sure, "
       "how many riders and how fast it worsens", 2),
    _C("excess_m_per_km", "m/km", "max(0, IRI − threshold), threshold 3.5 m/km by default (`--iri-threshold`)", 2),
    _C("confidence", "0.1–1", "clip(1 − CI width / (2·IRI), 0.1, 1): a tight CI counts fully", 2),
    _C("exposure", "log10(passengers/day)", "log10(1 + passes_per_day × occupancy), 30 passengers/bus by default "
       "(`--occupancy`)", 2),
    _C("trend_factor", "1–2", "1 + clip(12·trend / IRI, 0, 1): worsening by its own IRI per year doubles the score", 3),
]
_PASS = [
    _C("bus_id", "", "bus that made the pass"),
    _C("bus_type", "", "bus type (selects the BRI→IRI calibration table)"),
    _C("t_enter_utc", "ISO 8601 UTC", "time the bus entered the segment (bus clock, ms)"),
    _C("t_exit_utc", "ISO 8601 UTC", "time the bus left the segment"),
    _C("speed_kmh", "km/h", "mean speed over the segment", 1),
    _C("speed_sd_kmh", "km/h", "standard deviation of the GPS speed inside the pass", 1),
    _C("bri_m_s2", "m/s²", "Bus Ride Index: W_k-weighted RMS vertical seat acceleration over the pass", 4),
    _C("vdv_m_s175", "m/s^1.75", "vibration dose value over the pass", 4),
    _C("iri_m_per_km", "m/km", "IRI of the pass by the deployment's estimator (column `estimator`; docs/estimators.md)", 2),
    _C("iri_sigma_m_per_km", "m/km", "1-σ uncertainty of that IRI", 2),
    _C("coverage", "0–1", "fraction of the pass time with valid acceleration", 2),
    _C("gps_quality", "0–1", "map-matching quality of the crossing", 2),
    _C("sigma_t_s", "s", "uncertainty of the entry/exit times", 2),
    _C("flags", "", "why the pass is not usable, `;`-separated (docs/map.md §2); empty = usable"),
]
_CHANGE = [
    _C("change_no", "", "1 = the segment's first detected change, then in time order"),
    _C("change_utc", "ISO 8601 UTC", "when the change happened, best estimate: halfway between the two passes that "
       "bracket it"),
    _C("last_pass_before_utc", "ISO 8601 UTC", "last usable pass before the change (the change is after it)"),
    _C("first_pass_after_utc", "ISO 8601 UTC", "first usable pass after the change (the change is before it)"),
    _C("kind", "", "`deterioration` (IRI went up) or `repair` (IRI went down)"),
    _C("iri_before_m_per_km", "m/km", "IRI between the previous change (or the first pass) and this one: geometric "
       "mean of the usable passes", 2),
    _C("iri_before_ci_low_m_per_km", "m/km", "lower end of its 95 % interval (t interval of the mean log IRI)", 2),
    _C("iri_before_ci_high_m_per_km", "m/km", "upper end of that interval", 2),
    _C("iri_after_m_per_km", "m/km", "IRI between this change and the next (or the last pass): geometric mean", 2),
    _C("iri_after_ci_low_m_per_km", "m/km", "lower end of its 95 % interval", 2),
    _C("iri_after_ci_high_m_per_km", "m/km", "upper end of that interval", 2),
    _C("relative_change_pct", "%", "IRI after / IRI before − 1, in percent (+ = rougher)", 1),
    _C("passes_before", "passes", "usable passes in the stretch before the change"),
    _C("passes_after", "passes", "usable passes in the stretch after it", None),
    _C("p_value", "0–1", "Monte Carlo p-value of the change-point test (docs/science.md §Change over time); reported "
       "when ≤ the significance level `--alpha`", 4),
    _C("z_score", "σ", "the test statistic: largest standardised difference of mean log IRI over the splits", 2),
]
_BUS = [
    _C("bus_id", "", "bus"),
    _C("gain", "ratio", "the bus's gain against the fleet (fleet cross-calibration, docs/calibration.md): its IRIs and "
       "BRIs are divided by it on the map; the fleet's median bus (or the anchor buses) = 1; since a drift step, the "
       "gain after it; 1 when not estimated (see health)", 4),
    _C("gain_ci_low", "ratio", "lower end of the gain's 95 % interval (bootstrap over segments); empty when not estimated", 4),
    _C("gain_ci_high", "ratio", "upper end of that interval", 4),
    _C("passes", "passes", "usable passes of the bus in the store"),
    _C("shared_segments", "segments", "segments the bus drives that at least one other bus drives too (what its gain "
       "is estimated from)"),
    _C("drift_alarm", "true/false", "a step in the bus's gain was detected (CUSUM on its residuals against the fleet)"),
    _C("drift_at", "ISO 8601 UTC", "estimated time of that step (empty without an alarm); passes since are corrected "
       "with the gain after it"),
    _C("health", "", "health flags, `;`-separated in CSV, a list in JSON (docs/calibration.md §Sensor health); empty = "
       "healthy"),
]
# Each estimator's result beside the chosen one (docs/estimators.md): after every other column.
_EST_PASS = [
    _C("estimator", "", "the estimator behind `iri_m_per_km`: `reconstruction` or `ratio`"),
    _C("iri_ratio_m_per_km", "m/km", "the paper's ratio IRI = BRI / b1(v) by the calibration table (log-log in v)", 2),
    _C("iri_ratio_sigma_m_per_km", "m/km", "1-σ uncertainty of the ratio IRI", 2),
    _C("iri_reconstruction_m_per_km", "m/km", "IRI of the golden car on the road profile reconstructed from the seat "
       "signal (empty: a flagged pass, whose reconstruction is not computed, or a record that could not be "
       "reconstructed)", 2),
    _C("iri_reconstruction_sigma_m_per_km", "m/km", "1-σ uncertainty of the reconstruction IRI", 2),
]
_EST_SEG = [
    _C("estimator", "", "the estimator behind `iri_m_per_km` and the class (the deployment's `[pipeline] estimator`)"),
    _C("iri_ratio_m_per_km", "m/km", "median ratio IRI (BRI / b1(v)) of the usable passes (empty unless measured)", 2),
    _C("iri_ratio_lo90_m_per_km", "m/km", "lower end of the ratio IRI's 90 % interval (docs/estimators.md)", 2),
    _C("iri_ratio_hi90_m_per_km", "m/km", "upper end of that interval", 2),
    _C("iri_reconstruction_m_per_km", "m/km", "median reconstruction IRI of the usable passes (empty unless measured)", 2),
    _C("iri_reconstruction_lo90_m_per_km", "m/km", "lower end of the reconstruction IRI's 90 % interval", 2),
    _C("iri_reconstruction_hi90_m_per_km", "m/km", "upper end of that interval", 2),
]
_PASS_CLASSES = {
    "ride_quality_class": _C("ride_quality_class", "", "Table 9 ride-quality class of the pass's BRI"),
    "lta_class": _C("lta_class", "", "LTA class of the pass's IRI"),
}


def columns(what: str, classes: Iterable[str] = (DEFAULT_CLASSES,)) -> list[Column]:
    """The columns of one export with the chosen class scheme(s) (``"lta"``, ``"table9"``)."""
    cls = [CLASS_SCHEMES[c] for c in classes]
    if what == "segments":
        return _SEG[:2] + [_C("road_class", "", "road class of the source (OSM `highway`)")] + _SEG[2:] + _AGG[:8] + \
            [_CLASS_COLS[c] for c in cls] + _AGG[8:] + _EST_SEG
    if what == "priorities":
        return _PRIO[:2] + _SEG + [c for c in _AGG if c.name in ("iri_m_per_km", "iri_ci_low_m_per_km", "iri_ci_high_m_per_km")] + \
            [_CLASS_COLS[c] for c in cls] + [c for c in _AGG if c.name in ("passes_usable", "buses", "passes_per_day",
                                                                           "trend_m_per_km_per_month", "first_seen_utc",
                                                                           "last_seen_utc")] + _PRIO[2:] + \
            [c for c in _EST_SEG if c.name in ("estimator", "iri_ratio_m_per_km", "iri_reconstruction_m_per_km")]
    if what == "passes":
        return _SEG[:5] + _PASS[:-1] + [_PASS_CLASSES[c] for c in cls] + _PASS[-1:] + _EST_PASS
    if what == "changes":  # no class columns: a change is a before/after IRI
        return _SEG[:5] + _CHANGE
    if what == "buses":
        return list(_BUS)
    raise ValueError(f"unknown export {what!r} (one of {', '.join(WHATS)})")


def column_names(what: str, classes: Iterable[str] = (DEFAULT_CLASSES,)) -> list[str]:
    return [c.name for c in columns(what, classes)]


def parse_classes(text: str) -> tuple[str, ...]:
    """``lta``, ``table9`` or both (``lta,table9``) → the schemes, in the order given."""
    got = tuple(dict.fromkeys(s.strip() for s in text.split(",") if s.strip()))
    bad = [s for s in got if s not in CLASS_SCHEMES]
    if bad or not got:
        raise ValueError(f"classes must be {' or '.join(CLASS_SCHEMES)} (or both, comma-separated), got {text!r}")
    return got


# ---- one count everywhere ------------------------------------------------------------------------
def is_measured(props: dict[str, Any]) -> bool:
    """The one definition: the aggregate has at least min_passes usable passes (`finalize` decided it)."""
    return bool(props.get("measured"))


def segment_counts(store: SegmentStoreProtocol) -> dict[str, int]:
    """``measured`` and ``seen`` segments of a store (module doc), and the ``min_passes`` behind it."""
    aggs = [a.properties for a in store.aggregates()]
    seen = sum(1 for p in aggs if int(p.get("passes_total", p.get("passes", 0)) or 0) > 0)
    mins = {int(p["min_passes"]) for p in aggs if p.get("min_passes") is not None}
    return {"measured": sum(1 for p in aggs if is_measured(p)), "seen": seen,
            "min_passes": min(mins) if mins else DEFAULT_MIN_PASSES}


def counts_about(counts: dict[str, int]) -> dict[str, Any]:
    """The count and its definition as exports state it (GeoJSON member ``busride``, summary.json)."""
    return {"segments_measured": counts["measured"], "segments_seen": counts["seen"], "min_passes": counts["min_passes"],
            "measured": f"at least {counts['min_passes']} usable passes (has an IRI)", "seen": "at least one pass"}


def measured_phrase(counts: dict[str, int]) -> str:
    """How every output states the count: '47 segments measured (≥ 3 usable passes) of 166 seen'."""
    return (f"{counts['measured']} segments measured (≥ {counts['min_passes']} usable passes) "
            f"of {counts['seen']} seen (≥ 1 pass)")


# ---- rows ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PriorityPolicy:
    iri_threshold: float = 3.5
    occupancy: float = 30.0
    min_confidence: float = 0.1


def _f(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else float("nan")


def score_parts(props: dict[str, Any], policy: PriorityPolicy = PriorityPolicy()) -> dict[str, float]:
    """The factors of the priority score (module doc); all 0 / NaN for an unmeasured segment."""
    iri = _f(props.get("iri_m_per_km"))
    if not is_measured(props) or not math.isfinite(iri) or iri <= 0:
        return {"priority_score": 0.0, "excess_m_per_km": 0.0, "confidence": float("nan"), "exposure": float("nan"),
                "trend_factor": float("nan")}
    excess = max(0.0, iri - policy.iri_threshold)
    lo, hi = _f(props.get("iri_ci_low")), _f(props.get("iri_ci_high"))
    width = hi - lo if math.isfinite(lo) and math.isfinite(hi) else 2 * iri
    confidence = min(max(1 - width / (2 * iri), policy.min_confidence), 1.0)
    ppd = _f(props.get("passes_per_day"))
    exposure = math.log10(1 + max(ppd, 0.0) * policy.occupancy) if math.isfinite(ppd) else 0.0
    trend = _f(props.get("trend_iri_per_month"))
    trend_factor = 1 + min(max(12 * trend / iri, 0.0), 1.0) if math.isfinite(trend) else 1.0
    return {"priority_score": excess * confidence * exposure * trend_factor, "excess_m_per_km": excess,
            "confidence": confidence, "exposure": exposure, "trend_factor": trend_factor}


def priority_score(props: dict[str, Any], policy: PriorityPolicy = PriorityPolicy()) -> float:
    return score_parts(props, policy)["priority_score"]


def iso_utc(t_s: Any) -> str | None:
    """Unix seconds → ISO 8601 UTC rounded to the millisecond (``2026-12-01T08:00:05.872Z``); None stays None."""
    t = _f(t_s)
    if not math.isfinite(t):
        return None
    return datetime.fromtimestamp(round(t, 3), tz=timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _segment_part(s: SegmentRecord) -> dict[str, Any]:
    return {"segment_id": s.segment_id, "road_name": s.road_name, "road_class": s.road_class, "direction": s.direction,
            "chainage_from_m": s.chainage_from_m, "chainage_to_m": s.chainage_to_m, "length_m": s.length_m,
            "_geometry": s.geometry}


def _aggregate_part(p: dict[str, Any] | None, min_passes: int) -> dict[str, Any]:
    p = p or {}
    usable = int(p.get("passes", 0) or 0)
    total = int(p.get("passes_total", usable) or 0)
    measured = is_measured(p)
    return {
        "status": "measured" if measured else "seen" if total else "unseen", "measured": measured,
        "min_passes": int(p.get("min_passes", min_passes) or min_passes), "passes_usable": usable, "passes_total": total,
        "buses": int(p.get("buses", 0) or 0),
        # Below min_passes a median of one or two passes is not an estimate: no IRI, no class.
        "iri_m_per_km": _f(p.get("iri_m_per_km")) if measured else float("nan"),
        "iri_ci_low_m_per_km": _f(p.get("iri_ci_low")) if measured else float("nan"),
        "iri_ci_high_m_per_km": _f(p.get("iri_ci_high")) if measured else float("nan"),
        "bri_m_s2": _f(p.get("bri_m_s2")) if measured else float("nan"),
        "speed_kmh": _f(p.get("speed_kmh")) if usable else float("nan"),
        "trend_m_per_km_per_month": _f(p.get("trend_iri_per_month")) if measured else float("nan"),
        "passes_per_day": _f(p.get("passes_per_day")) if usable else float("nan"),
        "ride_quality_class": (p.get("ride_quality_class") or "") if measured else "",
        "lta_class": (p.get("lta_class") or "") if measured else "",
        "first_seen_utc": iso_utc(p.get("first_seen_s")), "last_seen_utc": iso_utc(p.get("last_seen_s")),
        "flag_counts": [f"{k}:{v}" for k, v in sorted((p.get("flag_counts") or {}).items())],
        "estimator": p.get("estimator") or "",
        **{f"iri_{e}{part}_m_per_km": _f(p.get(f"iri_{e}{part}" + ("_m_per_km" if not part else ""))) if measured else float("nan")
           for e in ("ratio", "reconstruction") for part in ("", "_lo90", "_hi90")},
    }


def segments_rows(store: SegmentStoreProtocol) -> list[dict[str, Any]]:
    """Every segment of the store (measured, seen or unseen), in id order."""
    aggs = {a.segment_id: a.properties for a in store.aggregates()}
    mp = segment_counts(store)["min_passes"]
    segs = {s.segment_id: s for s in store.segments()}
    for sid in aggs.keys() - segs.keys():  # passes on a segment the store has no geometry for
        segs[sid] = SegmentRecord(sid)
    return [{**_segment_part(segs[sid]), **_aggregate_part(aggs.get(sid), mp)} for sid in sorted(segs)]


def priorities(store: SegmentStoreProtocol, top: int | None = None, policy: PriorityPolicy = PriorityPolicy()) -> list[dict[str, Any]]:
    """The ranked measured segments, best-to-fix first (rank 1). Unmeasured segments are not ranked."""
    segs = {s.segment_id: s for s in store.segments()}
    mp = segment_counts(store)["min_passes"]
    rows = []
    for a in store.aggregates():
        if not is_measured(a.properties):
            continue
        s = segs.get(a.segment_id) or SegmentRecord(a.segment_id)
        rows.append({**_segment_part(s), **_aggregate_part(a.properties, mp), **score_parts(a.properties, policy)})
    rows.sort(key=lambda r: (-r["priority_score"], -(r["iri_m_per_km"] if math.isfinite(r["iri_m_per_km"]) else -1),
                             r["segment_id"]))
    for i, r in enumerate(rows, 1):
        r["rank"] = i
    return rows[:top] if top else rows


# The pass model's fields (`PassRecord`, via PASS_COLUMNS) under their export names; the check keeps
# the export complete when a field is added to the model.
_PASS_NAMES = {"t_enter_ns": "t_enter_utc", "t_exit_ns": "t_exit_utc", "iri_sigma": "iri_sigma_m_per_km",
               "iri_ratio_sigma": "iri_ratio_sigma_m_per_km", "iri_reconstruction_sigma": "iri_reconstruction_sigma_m_per_km"}
if sorted(_PASS_NAMES.get(c, c) for c in PASS_COLUMNS) != sorted(
        {c.name for c in _PASS + _EST_PASS} | {"segment_id", "ride_quality_class", "lta_class"}):  # pragma: no cover
    raise TypeError("the passes export no longer lists the fields of PassRecord: update _PASS together with the model")


def passes_rows(store: SegmentStoreProtocol, segment_id: str | None = None) -> list[dict[str, Any]]:
    """One row per stored pass (usable or flagged), with its segment's road, direction and chainage."""
    segs = {s.segment_id: s for s in store.segments()}
    out = []
    for p in store.passes(segment_id):
        s = segs.get(p.segment_id) or SegmentRecord(p.segment_id)
        row = _segment_part(s)
        for c in PASS_COLUMNS:
            v = getattr(p, c)
            if c in ("t_enter_ns", "t_exit_ns"):
                v = iso_utc(v / 1e9)
            elif isinstance(v, tuple):
                v = list(v)
            row[_PASS_NAMES.get(c, c)] = v
        out.append(row)
    return out


def changes_rows(store: SegmentStoreProtocol, params: ChangeParams = DEFAULT_PARAMS) -> list[dict[str, Any]]:
    """One row per detected change (`busride.pipeline.passes.changes`), by segment id, then in time order."""
    segs = {s.segment_id: s for s in store.segments()}
    out = []
    for sid, found in sorted(segment_changes(pass_series(store.passes(usable_only=True)), params).items()):
        part = _segment_part(segs.get(sid) or SegmentRecord(sid))
        for no, c in enumerate(found, 1):
            out.append({**part, "change_no": no, "change_utc": iso_utc(c.t_s), "last_pass_before_utc": iso_utc(c.t_before_s),
                        "first_pass_after_utc": iso_utc(c.t_after_s), "kind": c.kind,
                        "iri_before_m_per_km": c.before.iri, "iri_before_ci_low_m_per_km": c.before.ci_low,
                        "iri_before_ci_high_m_per_km": c.before.ci_high, "iri_after_m_per_km": c.after.iri,
                        "iri_after_ci_low_m_per_km": c.after.ci_low, "iri_after_ci_high_m_per_km": c.after.ci_high,
                        "relative_change_pct": 100.0 * c.relative_change, "passes_before": c.before.passes,
                        "passes_after": c.after.passes, "p_value": c.p_value, "z_score": c.z})
    return out


def buses_rows(store: SegmentStoreProtocol) -> list[dict[str, Any]]:
    """The store's per-bus table (the fleet cross-calibration), one row per bus in id order."""
    return [{"bus_id": b.bus_id, "gain": b.gain, "gain_ci_low": b.gain_ci_low, "gain_ci_high": b.gain_ci_high,
             "passes": b.passes, "shared_segments": b.shared_segments, "drift_alarm": bool(b.drift_alarm),
             "drift_at": iso_utc(b.drift_at_ns / 1e9) if b.drift_at_ns is not None else "", "health": list(b.health)}
            for b in store.buses()]


def rows_for(what: str, store: SegmentStoreProtocol, *, top: int | None = None, segment_id: str | None = None,
             policy: PriorityPolicy = PriorityPolicy(), change_params: ChangeParams = DEFAULT_PARAMS) -> list[dict[str, Any]]:
    if what == "segments":
        return segments_rows(store)
    if what == "priorities":
        return priorities(store, top, policy)
    if what == "passes":
        return passes_rows(store, segment_id)
    if what == "changes":
        return changes_rows(store, change_params)
    if what == "buses":
        return buses_rows(store)
    raise ValueError(f"unknown export {what!r} (one of {', '.join(WHATS)})")


def rounded(rows: list[dict[str, Any]], cols: list[Column]) -> list[dict[str, Any]]:
    """Numbers rounded to each column's documented precision (docs/exports.md), NaN kept as NaN."""
    digits = {c.name: c.digits for c in cols if c.digits is not None}
    out = []
    for r in rows:
        r2 = dict(r)
        for k, d in digits.items():
            v = r2.get(k)
            if isinstance(v, float) and math.isfinite(v):
                r2[k] = round(v, d) + 0.0  # + 0.0: no "-0.0" in the file
        out.append(r2)
    return out


# ---- the data dictionary ------------------------------------------------------------------------
_TITLES = {"segments": "segments: every segment of the store, measured or not",
           "priorities": "priorities: measured segments ranked for maintenance",
           "passes": "passes: every pass of every bus (usable or flagged)",
           "changes": "changes: detected changes of a segment's IRI over time (deterioration, repair)",
           "buses": "buses: the per-bus table (gain against the fleet, drift alarm, health)"}


def data_dictionary(whats: Iterable[str] = WHATS) -> str:
    """The data dictionary (Markdown): every column, its unit, meaning and precision. docs/exports.md
    holds this text verbatim (tested) and the GeoPackage carries it in gpkg_metadata."""
    both = tuple(CLASS_SCHEMES)
    lines = []
    for w in whats:
        lines += [f"### {_TITLES[w]}", "", "| column | unit | meaning | precision |", "|---|---|---|---|"]
        for c in columns(w, both):
            prec = "" if c.digits is None else f"{10 ** -c.digits:g}" if c.digits else "1"
            lines.append(f"| `{c.name}` | {c.unit} | {c.meaning} | {prec} |")
        lines.append("")
    return "\n".join(lines)


__all__ = ["CLASS_SCHEMES", "Column", "changes_rows", "DEFAULT_CLASSES", "PriorityPolicy", "WHATS", "column_names", "columns",
           "buses_rows", "counts_about", "data_dictionary", "is_measured", "iso_utc", "measured_phrase", "parse_classes", "passes_rows", "priorities",
           "priority_score", "rounded", "rows_for", "score_parts", "segment_counts", "segments_rows"]
