"""Per-segment aggregation, mergeable across workers and time windows.

Design (docs/map.md §Aggregation): the mergeable state of a segment is the *set of its passes'
values keyed by the pass's natural key* (bus_id, t_enter_ns). Merging is a dict union, so it is
associative, commutative and idempotent (a pass seen by two workers, or re-sent, counts once), and
the finalised statistics are computed exactly from the merged set: the median has no sketch error.
At busride's scale (a few thousand passes per segment per year, ~40 bytes each) exact values are
cheaper than being clever; a t-digest could replace `_Values` if a segment ever held millions.
Unusable (flagged) passes are kept only as a count per flag (also keyed, so merges dedupe).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from datetime import datetime, timezone
from typing import Any, Iterable, Mapping

import numpy as np
from scipy import stats

from busride.pipeline.passes._science import lta_class, ride_quality_class
from busride.pipeline.science.changepoint import theil_sen
from busride.pipeline.science.estimator_error import shared_error_rel
from busride.pipeline.science.recon_error import reconstruction_shared_rel

SECONDS_PER_MONTH = 30.4375 * 86400.0
DEFAULT_MIN_PASSES = 3
_MAX_TREND_POINTS = 400  # Theil–Sen on at most this many passes (evenly spaced in time order)
_MAD_SCALE = 1.0 / 0.6744897501960817  # MAD → σ for normal data (1/Φ⁻¹(¾))
#: What the aggregate keeps of a usable pass (the pass model's field names), in this order.
USABLE_FIELDS = ("iri_m_per_km", "bri_m_s2", "speed_kmh", "iri_ratio_m_per_km", "iri_ratio_sigma",
                 "iri_reconstruction_m_per_km", "iri_reconstruction_sigma", "iri_sigma")
Z90 = 1.6448536269514722   # two-sided 90 % normal quantile


def _median(a: np.ndarray) -> float:
    """``np.median`` of a 1-d array, bit for bit (NaN if it holds a NaN; the mean of the two middle
    values for an even count), without its general machinery: ≈ 3 µs instead of 15 on a segment's
    passes, and every map update computes a handful per touched segment."""
    s = np.sort(a, axis=None)
    n = s.size
    if n == 0 or np.isnan(s[-1]):
        return float("nan")
    k = n // 2
    return float(s[k] if n % 2 else (s[k - 1] + s[k]) / 2)


def segment_interval(values: np.ndarray, sigmas: np.ndarray, estimator: str, *, length_m: float | None = None,
                     shared_rel: float = 0.0, confidence: float = 0.90) -> tuple[float, float, float, float]:
    """The one segment interval (docs/estimators.md §Segment interval): ``(median, low, high,
    se_estimator_rel)`` of a segment's IRI from its passes' estimates and their 1 σ.

    In log IRI, σ² = SE(median)² + σ_estimator² + σ_shared²: the scatter between the passes (robust:
    MAD) shrinks with their number as the median's standard error 1.2533 · s / √n; the estimator's
    error that every pass of the segment shares does not (`estimator_shared_rel`: measured per
    estimator and segment length), nor do ``shared_rel`` (the calibration's b1 SE and the bus gains'
    SE, combined by the caller). One pass: its own σ (which holds the estimator's part) and
    ``shared_rel``. Low/high are ``median · exp(∓ z σ)`` at ``confidence`` (two-sided)."""
    ok = np.isfinite(values)
    v = values[ok]
    s = sigmas[ok]
    nan = float("nan")
    if v.size == 0:
        return nan, nan, nan, nan
    med = _median(v)
    if not med > 0:
        return med, nan, nan, nan
    s_fin = s[np.isfinite(s)]
    sig_pass_rel = _median(s_fin) / med if s_fin.size else 0.0
    se_est = estimator_shared_rel(estimator, length_m, v, s)
    if v.size == 1:
        rel = math.hypot(sig_pass_rel, shared_rel)
    else:
        scatter_rel = _MAD_SCALE * _median(np.abs(v - med)) / med
        rel = math.sqrt((1.2533 * scatter_rel) ** 2 / v.size + se_est ** 2 + shared_rel ** 2)
    zq = _z(confidence)
    return med, med * math.exp(-zq * rel), med * math.exp(zq * rel), se_est


def estimator_shared_rel(estimator: str, length_m: float | None, iri: np.ndarray, sigma: np.ndarray) -> float:
    """The estimator's error that every pass of a segment shares (relative, 1 σ of log IRI).

    Ratio: a road reads high or low through b1(v) at every pass, so all of a pass's σ (the calibration
    table's scatter between roads) is shared — never less than the figure measured on simulated truth
    for the segment's length (`science.estimator_error`; short segments err more). Reconstruction:
    the shared error measured on simulated truth for the segment's length
    (`science.recon_error.reconstruction_shared_rel`: band extrapolation, the neighbouring road
    in every record, the fleet's mean model mismatch); the rest of its error is per pass (noise,
    speed, each bus's own mismatch) and is in the passes' scatter (docs/estimators.md)."""
    if estimator == "reconstruction":
        return reconstruction_shared_rel(length_m)
    rel = sigma / iri
    rel = rel[np.isfinite(rel) & (rel > 0)]
    pass_rel = _median(rel) if rel.size else 0.0
    return max(pass_rel, shared_error_rel(length_m, "ratio"))


@dataclass
class SegmentAggregate:
    """Mergeable state of one segment. ``usable[(bus, t_enter_ns)] = (iri, bri, speed_kmh,
    iri_ratio, iri_ratio_sigma, iri_reconstruction, iri_reconstruction_sigma, iri_sigma)``
    (`USABLE_FIELDS`); ``flagged[(bus, t_enter_ns)] = flags``."""

    segment_id: str
    usable: dict[tuple[str, int], tuple[float, ...]] = field(default_factory=dict)
    flagged: dict[tuple[str, int], tuple[str, ...]] = field(default_factory=dict)
    bus_types: dict[str, str] = field(default_factory=dict)   # bus → bus type (selects the calibration's SE)
    estimators: dict[tuple[str, int], str] = field(default_factory=dict)   # which estimator drove iri_m_per_km

    def add(self, p: Any) -> None:
        """Add one pass (a `PassRecord`); a later version of the same pass replaces it."""
        key = (p.bus_id, int(p.t_enter_ns))
        self.bus_types[p.bus_id] = str(getattr(p, "bus_type", "") or "")
        if p.flags:
            self.usable.pop(key, None)
            self.estimators.pop(key, None)
            self.flagged[key] = tuple(p.flags)
        else:
            self.flagged.pop(key, None)
            self.usable[key] = tuple(float(getattr(p, f, float("nan"))) for f in USABLE_FIELDS)
            self.estimators[key] = str(getattr(p, "estimator", "") or "")

    def merge(self, other: "SegmentAggregate") -> "SegmentAggregate":
        return merge(self, other)

    def finalize(self, min_passes: int = DEFAULT_MIN_PASSES, confidence: float = 0.95,
                 context: "IntervalContext | None" = None) -> dict[str, Any]:
        return finalize(self, min_passes, confidence, context)


def merge(a: SegmentAggregate, b: SegmentAggregate) -> SegmentAggregate:
    """Union of two states of the same segment (b wins on a key present in both: same pass)."""
    if a.segment_id != b.segment_id:
        raise ValueError(f"cannot merge aggregates of different segments {a.segment_id!r} and {b.segment_id!r}")
    out = SegmentAggregate(a.segment_id, dict(a.usable), dict(a.flagged), {**a.bus_types, **b.bus_types},
                           dict(a.estimators))
    for k, v in b.usable.items():
        out.flagged.pop(k, None)
        out.usable[k] = v
        if k in b.estimators:
            out.estimators[k] = b.estimators[k]
    for k, f in b.flagged.items():
        if k not in b.usable:
            out.usable.pop(k, None)
            out.estimators.pop(k, None)
            out.flagged[k] = f
    return out


def aggregate_passes(passes: Iterable[Any]) -> dict[str, SegmentAggregate]:
    """Group passes by segment into aggregate states."""
    out: dict[str, SegmentAggregate] = {}
    for p in passes:
        agg = out.get(p.segment_id)
        if agg is None:
            agg = out[p.segment_id] = SegmentAggregate(p.segment_id)
        agg.add(p)
    return out


def merge_all(*groups: dict[str, SegmentAggregate]) -> dict[str, SegmentAggregate]:
    out: dict[str, SegmentAggregate] = {}
    for g in groups:
        for sid, agg in g.items():
            out[sid] = merge(out[sid], agg) if sid in out else merge(SegmentAggregate(sid), agg)
    return out


def median_ci(sorted_x: np.ndarray, confidence: float = 0.95) -> tuple[float, float]:
    """Distribution-free CI of the median from order statistics (binomial(n, ½)).

    Ranks j < k with P(X_(j) ≤ median ≤ X_(k)) ≥ confidence. For n < 6 no pair reaches 95 %:
    we return (min, max), whose coverage is 1 − 2^(1−n) (75 % at n = 3, 94 % at n = 5) — documented, conservative
    width, lower coverage."""
    n = sorted_x.size
    if n == 0:
        return float("nan"), float("nan")
    j = _median_ci_rank(int(n), float(confidence))
    lo, hi = sorted_x[j], sorted_x[n - 1 - j]
    return float(lo), float(hi)


@lru_cache(maxsize=4096)
def _median_ci_rank(n: int, confidence: float) -> int:
    """The largest j whose [x_(j), x_(n-1-j)] (0-based) covers the median with ≥ ``confidence``
    (0 when none does): it covers it when j+1 ≤ B ≤ n-1-j, B = #values below it ~ Bin(n, ½).
    Depends on n alone, and scipy's binomial CDF costs ≈ 0.1 ms a call: once per n."""
    j = np.arange(0, (n + 1) // 2)
    cover = stats.binom.cdf(n - j - 1, n, 0.5) - stats.binom.cdf(j, n, 0.5)
    ok = np.flatnonzero(cover >= confidence)
    return int(ok.max()) if ok.size else 0


def theil_sen_per_month(t_s: np.ndarray, y: np.ndarray) -> float:
    """Robust trend (median of pairwise slopes) of y per month of event time: the one Theil–Sen
    (`science.changepoint.theil_sen`, thinned evenly to 400 passes), in a fixed order of the set."""
    order = np.lexsort((y, t_s))  # the same set gives the same thinning, whatever order it came in
    return theil_sen([(t_s[order], y[order])], max_points=_MAX_TREND_POINTS)[0].slope * SECONDS_PER_MONTH


def _iso(t_ns: int) -> str:
    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).isoformat().replace("+00:00", "Z")


@dataclass(frozen=True)
class BusGain:
    """One bus's correction, applied at aggregation (docs/calibration.md §Fleet cross-calibration):
    its passes' IRI and BRI are divided by its gain. After a detected drift step (``drift_at_ns``)
    ``gain`` is the bus's gain since the step and ``gain_before`` the one before it. Passes keep their
    raw values in the store; the correction lives in the store's per-bus table."""

    gain: float = 1.0
    gain_se_rel: float = 0.0          # relative SE of the gain (from its CI): shared by the bus's passes
    gain_before: float | None = None  # None: no drift step (the same gain throughout)
    drift_at_ns: int | None = None

    def at(self, t_ns: np.ndarray) -> np.ndarray:
        """The gain that applies to passes entering at ``t_ns``."""
        t = np.asarray(t_ns)
        if self.drift_at_ns is None or self.gain_before is None:
            return np.full(t.shape, float(self.gain))
        return np.where(t >= self.drift_at_ns, float(self.gain), float(self.gain_before))


@dataclass(frozen=True)
class IntervalContext:
    """What a segment's interval carries besides its passes' spread (docs/calibration.md §Segment
    intervals): the segment's length (the estimator's shared error depends on it), the calibration
    tables by bus type (their ``b1_se_rel``) and the fleet's per-bus gains."""

    length_m: float | None = None
    calibration: Mapping[str, Any] | None = None
    gains: Mapping[str, BusGain] | None = None
    estimator: str = "ratio"


def _table_for(calibration: Mapping[str, Any] | None, bus_type: str) -> Any:
    """The bus type's table as the windowing picks it (its own, else ``default``, else the only one)."""
    if not calibration:
        return None
    t = calibration.get(bus_type) or calibration.get("default")
    if t is None and len(calibration) == 1:
        t = next(iter(calibration.values()))
    return t


def calibration_se_rel(calibration: Mapping[str, Any] | None, bus_types: list[str], speed_kmh: np.ndarray) -> float:
    """The calibration's relative SE for a segment's passes: the mean of their tables' b1_se_rel at
    their speeds. A mean, not a root-mean-square over √n: every pass of a bus type uses the same
    fitted b1, so the error is shared (fully correlated), and it is the same on every segment."""
    if not calibration or not bus_types:
        return 0.0
    se = np.zeros(len(bus_types))
    types, inv = np.unique(np.array(bus_types), return_inverse=True)
    for j, bt in enumerate(types.tolist()):
        t = _table_for(calibration, bt)
        if t is None or not getattr(t, "b1_se_known", False):
            continue
        sel = inv == j
        se[sel] = np.nan_to_num(np.asarray(t.b1_se_rel_at(speed_kmh[sel]), float), nan=0.0)
    return float(se.mean())


@lru_cache(maxsize=8)
def _z(confidence: float) -> float:
    """The two-sided normal quantile of ``confidence`` (1.96 for 95 %)."""
    return float(stats.norm.ppf(0.5 + confidence / 2))


def _widen(med: float, lo: float, hi: float, z_shared: float) -> tuple[float, float]:
    """Combine an interval of the median with a shared relative error in log space: each side's
    log half-width and z·σ_shared add in quadrature (independent errors)."""
    if not (med > 0) or z_shared <= 0:
        return lo, hi
    dlo = math.log(med / lo) if lo > 0 else math.inf
    dhi = math.log(hi / med) if hi > 0 else 0.0
    return (med * math.exp(-math.hypot(dlo, z_shared)) if math.isfinite(dlo) else 0.0,
            med * math.exp(math.hypot(dhi, z_shared)))


def finalize(agg: SegmentAggregate, min_passes: int = DEFAULT_MIN_PASSES, confidence: float = 0.95,
             context: IntervalContext | None = None) -> dict[str, Any]:
    """The reported statistics of a segment (the map's and exports' properties).

    ``iri_ci_low``/``iri_ci_high`` is the segment's interval at ``confidence``, by `segment_interval`
    for the estimator that drives the segment: the passes' scatter combined with the errors every pass
    of the segment shares — the estimator's for the segment's length, the calibration's b1 SE and the
    gains' SE (``iri_se_*_rel``). The passes' order-statistics CI alone stays as
    ``iri_ci_passes_low/high``. With per-bus gains in ``context`` each pass's IRI and BRI are divided
    by its bus's gain first."""
    ctx = context or IntervalContext()
    keys = sorted(agg.usable)
    n = len(keys)
    all_t = [k[1] for k in agg.usable] + [k[1] for k in agg.flagged]
    flag_counts: dict[str, int] = {}
    for f in agg.flagged.values():
        for name in f:
            flag_counts[name] = flag_counts.get(name, 0) + 1
    props: dict[str, Any] = {
        "segment_id": agg.segment_id,
        "passes": n,
        "passes_total": n + len(agg.flagged),
        "buses": len({k[0] for k in keys}),
        "flag_counts": dict(sorted(flag_counts.items())),
        "first_seen": _iso(min(all_t)) if all_t else None,
        "last_seen": _iso(max(all_t)) if all_t else None,
        "first_seen_s": min(all_t) / 1e9 if all_t else None,
        "last_seen_s": max(all_t) / 1e9 if all_t else None,
        "measured": n >= min_passes,
        "min_passes": min_passes,
    }
    nan = float("nan")
    if n == 0:
        props.update(_estimator_props(agg, keys))
        props.update(iri_m_per_km=nan, iri_ci_low=nan, iri_ci_high=nan, iri_mad=nan, bri_m_s2=nan, bri_ci_low=nan,
                     bri_ci_high=nan, bri_mad=nan, speed_kmh=nan, trend_iri_per_month=nan, passes_per_day=0.0,
                     ride_quality_class="", lta_class="", iri_ci_passes_low=nan, iri_ci_passes_high=nan,
                     iri_se_estimator_rel=nan, iri_se_calibration_rel=nan, iri_se_gain_rel=nan, iri_se_shared_rel=nan,
                     gain_corrected=False)
        return props
    vals = np.array([agg.usable[k] for k in keys])
    iri, bri, spd = vals[:, 0], vals[:, 1], vals[:, 2]
    t_ns = np.array([k[1] for k in keys], np.int64)
    buses = [k[0] for k in keys]
    se_gain, corrected = 0.0, False
    g_pass: np.ndarray | None = None  # each pass's gain, when any differs from 1
    if ctx.gains:
        ub, inv = np.unique(np.array(buses), return_inverse=True)
        g = np.ones(n)
        for j, b in enumerate(ub.tolist()):
            bg = ctx.gains.get(b)
            if bg is None:
                continue
            sel = inv == j
            g[sel] = bg.at(t_ns[sel])
            # the pass-share-weighted gain errors, added linearly: most of a gain's SE is its group's
            # anchor (fleet_gains), shared by every bus of the group, and a segment's buses are of one
            # group (a shared segment is what links them); the rest (the bootstrap) is overstated
            se_gain += sel.mean() * float(bg.gain_se_rel)
        corrected = bool(np.any(g != 1.0))
        if corrected:
            iri, bri, g_pass = iri / g, bri / g, g
    t = t_ns.astype(float) / 1e9
    # a pass the chosen estimator could not read (NaN: e.g. no raw record) does not make the median NaN
    fin = np.isfinite(iri)
    if not fin.all() and fin.any():
        iri, t_iri = iri[fin], t[fin]
    else:
        t_iri = t
    iri_s, bri_s = np.sort(iri), np.sort(bri)
    iri_med, bri_med = _median(iri_s), _median(bri_s)
    plo, phi = median_ci(iri_s, confidence)
    blo, bhi = median_ci(bri_s, confidence)
    se_cal = calibration_se_rel(ctx.calibration, [agg.bus_types.get(b, "") for b in buses], spd)
    shared = math.hypot(se_cal, se_gain)
    props.update(_estimator_props(agg, keys, g_pass, ctx.length_m, shared))
    sig = vals[:, USABLE_FIELDS.index("iri_sigma")] / (g_pass if g_pass is not None else 1.0)
    _, ilo, ihi, se_est = segment_interval(iri, sig[fin] if fin.any() else sig, props["estimator"] or ctx.estimator,
                                           length_m=ctx.length_m, shared_rel=shared, confidence=confidence)
    se_shared = math.sqrt(se_est ** 2 + se_cal ** 2 + se_gain ** 2)
    blo, bhi = _widen(bri_med, blo, bhi, _z(confidence) * se_gain)   # BRI is measured: only the gains' error is shared
    span_days = max((t.max() - t.min()) / 86400.0, 1.0)  # at least one day: avoid inflating a burst
    props.update(
        iri_m_per_km=iri_med, iri_ci_low=ilo, iri_ci_high=ihi, iri_mad=float(_MAD_SCALE * _median(np.abs(iri - iri_med))),
        bri_m_s2=bri_med, bri_ci_low=blo, bri_ci_high=bhi, bri_mad=float(_MAD_SCALE * _median(np.abs(bri - bri_med))),
        speed_kmh=_median(spd),
        trend_iri_per_month=theil_sen_per_month(t_iri, iri) if iri.size >= 5 and (t_iri.max() - t_iri.min()) >= 86400.0 else nan,
        passes_per_day=float(n / span_days),
        ride_quality_class=ride_quality_class(bri_med) if math.isfinite(bri_med) else "",
        lta_class=lta_class(iri_med) if math.isfinite(iri_med) else "",
        iri_ci_passes_low=plo, iri_ci_passes_high=phi, iri_se_estimator_rel=se_est, iri_se_calibration_rel=se_cal,
        iri_se_gain_rel=se_gain, iri_se_shared_rel=se_shared, gain_corrected=corrected,
    )
    return props


@dataclass
class Summarizer:
    """The one way a process turns a segment's passes into its properties: ``finalize`` with the
    segment's `IntervalContext` (length from the segments, calibration tables by bus type, the
    fleet's per-bus gains). The stage, the aggregator and a recomputation after new gains all call it,
    so live, replay and recomputed maps agree. ``summarizer(segment_id, passes)`` is the
    ``summarize`` callable of ``store.record_passes``."""

    min_passes: int = DEFAULT_MIN_PASSES
    lengths_m: dict[str, float] = field(default_factory=dict)
    calibration: Mapping[str, Any] | None = None
    gains: dict[str, BusGain] = field(default_factory=dict)
    confidence: float = 0.95

    def context(self, segment_id: str) -> IntervalContext:
        length = self.lengths_m.get(segment_id)
        return IntervalContext(length_m=length if length and length > 0 else None, calibration=self.calibration,
                               gains=self.gains or None)

    def finalize(self, agg: SegmentAggregate) -> dict[str, Any]:
        return finalize(agg, self.min_passes, self.confidence, self.context(agg.segment_id))

    def __call__(self, segment_id: str, passes: Iterable[Any]) -> dict[str, Any]:
        agg = SegmentAggregate(segment_id)
        for p in passes:
            agg.add(p)
        return self.finalize(agg)


def _estimator_props(agg: SegmentAggregate, keys: list[tuple[str, int]], gains: np.ndarray | None = None,
                     length_m: float | None = None, shared_rel: float = 0.0) -> dict[str, Any]:
    """Each estimator's segment median and 90 % `segment_interval`, and the estimator that drives the
    map. ``gains`` (one per key): the buses' gains, divided out of every estimator's IRI and σ."""
    names = [agg.estimators.get(k, "") for k in keys]
    chosen = max(sorted(set(names)), key=names.count) if names else ""
    out: dict[str, Any] = {"estimator": chosen}
    vals = np.array([agg.usable[k] for k in keys], float).reshape(len(keys), len(USABLE_FIELDS))
    if gains is not None:  # the IRI columns and their σ (not BRI, speed)
        iri_cols = [USABLE_FIELDS.index(c) for c in USABLE_FIELDS if c.startswith("iri_")]
        vals[:, iri_cols] /= gains[:, None]
    for name in ("ratio", "reconstruction"):
        i = USABLE_FIELDS.index(f"iri_{name}_m_per_km")
        med, lo, hi, _ = segment_interval(vals[:, i], vals[:, i + 1], name, length_m=length_m, shared_rel=shared_rel)
        out[f"iri_{name}_m_per_km"] = med
        out[f"iri_{name}_lo90"] = lo
        out[f"iri_{name}_hi90"] = hi
        out[f"passes_{name}"] = int(np.count_nonzero(np.isfinite(vals[:, i])))
    return out
