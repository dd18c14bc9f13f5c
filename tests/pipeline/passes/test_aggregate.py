"""Aggregation: mergeable (halves == all), exact median, order-statistic CI, trend, min passes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from busride.pipeline.passes.aggregate import SegmentAggregate, _median, _median_ci_rank, aggregate_passes, finalize, median_ci, merge, merge_all, theil_sen_per_month
from busride.storage.segments import PassRecord

DAY = 86400 * 10**9


def _passes(n=200, seed=0, segs=("a", "b", "c"), slope_per_day=0.0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        seg = segs[i % len(segs)]
        t = 1_700_000_000 * 10**9 + i * DAY // 4
        iri = 3.0 + rng.normal(0, 0.5) + slope_per_day * (i / 4)
        flags = ("stop_inside",) if i % 7 == 0 else ()
        recon = iri * (1 + 0.03 * math.sin(i))   # every estimator's result rides along (docs/estimators.md)
        out.append(PassRecord(seg, f"bus{i % 11}", t, t + 10**10, "default", 40.0, 1.0, 1.0, 1.0, 0.1, iri * 0.14,
                              0.5, iri, 0.4, "", "", flags, iri, 0.4, recon, 0.1, "ratio"))
    return out


def test_merged_halves_equal_all():
    ps = _passes()
    rng = np.random.default_rng(1)
    idx = rng.permutation(len(ps))
    a = aggregate_passes([ps[i] for i in idx[:90]])
    b = aggregate_passes([ps[i] for i in idx[90:]])
    whole = aggregate_passes(ps)
    merged = merge_all(a, b)
    assert sorted(merged) == sorted(whole)
    for sid in whole:
        assert finalize(merged[sid]) == finalize(whole[sid])
        assert finalize(merge(whole[sid], whole[sid])) == finalize(whole[sid])  # idempotent: duplicates count once
    # commutative
    assert finalize(merge_all(b, a)["a"]) == finalize(whole["a"])


def test_statistics_against_numpy_and_scipy():
    ps = [p for p in _passes(seed=3) if p.segment_id == "a"]
    usable = [p for p in ps if not p.flags]
    props = finalize(aggregate_passes(ps)["a"])
    iri = np.array([p.iri_m_per_km for p in usable])
    assert props["passes"] == len(usable) and props["passes_total"] == len(ps)
    assert props["buses"] == len({p.bus_id for p in usable})
    assert props["iri_m_per_km"] == pytest.approx(np.median(iri))
    assert props["bri_m_s2"] == pytest.approx(np.median(iri * 0.14))
    assert props["iri_ci_low"] < props["iri_m_per_km"] < props["iri_ci_high"]
    assert props["iri_mad"] == pytest.approx(stats.median_abs_deviation(iri, scale="normal"))
    assert props["flag_counts"] == {"stop_inside": len(ps) - len(usable)}
    assert props["measured"] and props["lta_class"] == "average"


def test_median_ci_coverage_is_at_least_nominal():
    rng = np.random.default_rng(2)
    for n in (10, 30, 101):
        hits = sum(lo <= 0 <= hi for lo, hi in (median_ci(np.sort(rng.standard_normal(n))) for _ in range(2000)))
        assert hits / 2000 >= 0.94, n
    assert median_ci(np.array([1.0, 2.0, 3.0])) == (1.0, 3.0)  # n < 6: min..max (75 % coverage)


def test_median_ci_rank_is_the_binomial_order_statistic():
    # the rank is cached per n: it must be the exact binomial choice, n = 1 … 200
    for n in range(1, 201):
        j = _median_ci_rank(n, 0.95)
        cover = stats.binom.cdf(n - j - 1, n, 0.5) - stats.binom.cdf(j, n, 0.5)
        wider_next = stats.binom.cdf(n - j - 2, n, 0.5) - stats.binom.cdf(j + 1, n, 0.5)
        assert (cover >= 0.95 or j == 0) and (wider_next < 0.95 or j + 1 > (n - 1) // 2), n
    assert [_median_ci_rank(n, 0.95) for n in (5, 6, 9, 20, 100)] == [0, 0, 1, 5, 39]


def test_the_fast_median_is_numpys_bit_for_bit():
    rng = np.random.default_rng(3)
    for trial in range(4000):
        n = int(rng.integers(0, 60)) if trial % 10 else int(rng.integers(60, 3000))
        a = rng.lognormal(0.5, 0.6, n) * rng.choice([1.0, 1e-3, 1e3])
        if n and trial % 7 == 0:
            a[rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
        with np.errstate(invalid="ignore"):
            ref = float(np.median(a)) if n else float("nan")
        got = _median(a)
        assert (math.isnan(ref) and math.isnan(got)) or got == ref, (n, got, ref)


def test_trend_theil_sen_per_month():
    ps = _passes(n=120, segs=("a",), slope_per_day=0.05)  # +0.05 m/km per day over 30 days (noise 0.5)
    props = finalize(aggregate_passes(ps)["a"])
    assert props["trend_iri_per_month"] == pytest.approx(0.05 * 30.4375, rel=0.25)
    t = np.arange(50) * 86400.0
    assert theil_sen_per_month(t, 2 + t / 86400.0) == pytest.approx(30.4375)


def test_minimum_passes_rule():
    ps = [p for p in _passes(n=30) if p.segment_id == "a" and not p.flags][:2]
    agg = aggregate_passes(ps)["a"]
    assert not finalize(agg, min_passes=3)["measured"]
    assert finalize(agg, min_passes=2)["measured"]
    assert math.isnan(finalize(SegmentAggregate("z"))["iri_m_per_km"])


def test_later_version_of_a_pass_replaces_it():
    p = _passes(n=1, segs=("a",))[0]
    agg = SegmentAggregate("a")
    agg.add(p)
    flagged = PassRecord(**{**p.__dict__, "flags": ("poor_gps",)})
    agg.add(flagged)
    assert finalize(agg)["passes"] == 0 and finalize(agg)["passes_total"] == 1


def test_each_estimators_median_and_interval_survive_merges():
    """The segment carries every estimator's median and 90 % interval; merging halves (in either
    order, with duplicates) gives exactly the whole set's values."""
    ps = _passes()
    whole = aggregate_passes(ps)
    merged = merge_all(aggregate_passes(ps[100:] + ps[:20]), aggregate_passes(ps[:100]))
    for sid in whole:
        f, g = finalize(whole[sid]), finalize(merged[sid])
        usable = [p for p in ps if p.segment_id == sid and not p.flags]
        assert f["estimator"] == g["estimator"] == "ratio"
        for name in ("ratio", "reconstruction"):
            v = np.array([getattr(p, f"iri_{name}_m_per_km") for p in usable])
            assert f[f"iri_{name}_m_per_km"] == g[f"iri_{name}_m_per_km"] == pytest.approx(float(np.median(v)))
            assert f[f"iri_{name}_lo90"] == g[f"iri_{name}_lo90"] < f[f"iri_{name}_m_per_km"] < f[f"iri_{name}_hi90"]
            assert f[f"passes_{name}"] == len(usable)
        assert f["iri_m_per_km"] == f["iri_ratio_m_per_km"] != f["iri_reconstruction_m_per_km"]


def test_segment_interval_one_pass_is_its_own_sigma_and_many_passes_shrink_to_the_shared_part():
    from busride.pipeline.passes.aggregate import _z, segment_interval
    from busride.pipeline.science.estimator_error import shared_error_rel
    from busride.pipeline.science.recon_error import reconstruction_shared_rel
    z = _z(0.90)
    med, lo, hi, _ = segment_interval(np.array([4.0]), np.array([0.2]), "reconstruction")
    assert (med, lo, hi) == (4.0, pytest.approx(4.0 * math.exp(-z * 0.05)), pytest.approx(4.0 * math.exp(z * 0.05)))
    rng = np.random.default_rng(3)
    v = 4.0 + rng.normal(0, 0.2, 4000)
    med, lo, hi, se = segment_interval(v, np.full(v.size, 0.2), "reconstruction", length_m=25.0)
    # SE of the median of 4000 → 0.1 %; the reconstruction's shared error measured for 25 m remains
    assert se == reconstruction_shared_rel(25.0) > reconstruction_shared_rel(100.0)
    assert math.log(hi / lo) / 2 == pytest.approx(z * math.hypot(1.2533 * 0.05 / math.sqrt(4000), se), rel=0.05)
    # the ratio: all of its passes' σ is shared, never less than the measured figure for the length
    for length in (25.0, 100.0):
        _, lo, hi, se = segment_interval(v, np.full(v.size, 0.2), "ratio", length_m=length)
        assert se == max(0.2 / med, shared_error_rel(length, "ratio"))
        assert se == shared_error_rel(25.0, "ratio") if length == 25.0 else 0.2 / med
        assert math.log(hi / lo) / 2 == pytest.approx(z * math.hypot(1.2533 * 0.05 / math.sqrt(4000), se), rel=0.05)
    # the calibration's and the gains' shared error add in quadrature
    _, lo2, hi2, _ = segment_interval(v, np.full(v.size, 0.2), "ratio", length_m=100.0, shared_rel=0.1)
    assert math.log(hi2 / lo2) / 2 == pytest.approx(z * math.sqrt(math.log(hi / lo) ** 2 / 4 / z ** 2 + 0.01), rel=1e-9)
    assert math.isnan(segment_interval(np.array([np.nan]), np.array([0.1]), "ratio")[0])


def test_merge_refuses_different_segments():
    with pytest.raises(ValueError, match="different segments"):
        merge(SegmentAggregate("a"), SegmentAggregate("b"))


def test_interval_adds_the_shared_errors_in_quadrature():
    from busride.pipeline.passes.aggregate import BusGain, IntervalContext
    from busride.pipeline.science.calibration import CalibrationTable
    from busride.pipeline.science.estimator_error import shared_error_rel

    ps = [PassRecord("a", f"bus{i % 2}", 10**18 + i * 10**9, 10**18 + i * 10**9 + 1, "std", 40.0, 1.0, 1.0, 1.0, 0.1,
                     0.4, 0.5, 4.0, 0.4, "", "", ()) for i in range(40)]
    agg = aggregate_passes(ps)["a"]
    z = stats.norm.ppf(0.975)
    # identical passes: the passes' spread is 0, the interval is the estimator's shared error alone: for the
    # ratio all of a pass's σ (10 % here), never less than the figure measured for the length (50 m: 10.5 %)
    assert shared_error_rel(50.0) > 0.1 > shared_error_rel(100.0)
    p = finalize(agg, context=IntervalContext(length_m=50.0))
    assert p["iri_ci_passes_low"] == p["iri_ci_passes_high"] == 4.0
    assert p["iri_ci_low"] == pytest.approx(4.0 * math.exp(-z * shared_error_rel(50.0)))
    assert p["iri_ci_high"] == pytest.approx(4.0 * math.exp(z * shared_error_rel(50.0)))
    # + a field calibration's b1 SE (5 %) and bus gains with their SE (bus0 ×1.1 ± 2 %, bus1 exact)
    table = CalibrationTable((20.0, 60.0), (0.1, 0.2), (0.9, 0.9), b1_se_rel=(0.05, 0.05))
    gains = {"bus0": BusGain(1.1, 0.02), "bus1": BusGain(1.0, 0.0)}
    p = finalize(agg, context=IntervalContext(length_m=100.0, calibration={"std": table}, gains=gains))
    assert p["iri_se_calibration_rel"] == pytest.approx(0.05)
    assert p["iri_se_gain_rel"] == pytest.approx(0.5 * 0.02)
    shared = math.sqrt(0.1 ** 2 + 0.05 ** 2 + 0.01 ** 2)   # at 100 m the passes' own 10 % exceeds the measured 7 %
    assert p["iri_se_shared_rel"] == pytest.approx(shared)
    assert p["gain_corrected"] and p["iri_m_per_km"] == pytest.approx(np.median([4.0 / 1.1] * 20 + [4.0] * 20))
    # a drift step: bus0's passes from t ≥ step divided by the new gain, before by the old one
    step = BusGain(1.3, 0.0, gain_before=1.0, drift_at_ns=10**18 + 20 * 10**9)
    assert list(step.at(np.array([10**18, 10**18 + 20 * 10**9]))) == [1.0, 1.3]
