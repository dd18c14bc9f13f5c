"""Fleet gains from shared segments (arrays) and the CUSUM, against known truth."""

from __future__ import annotations

import numpy as np
import pytest

from busride.pipeline.science.drift import cusum
from busride.pipeline.science.fleet_gains import fit_fleet_gains


def _fleet(seed=0, n_bus=20, n_seg=120, per=6, noise=0.08):
    rng = np.random.default_rng(seed)
    g = rng.uniform(-0.1, 0.1, n_bus)
    s = rng.uniform(0.5, 2.0, n_seg)
    bus, seg, y = [], [], []
    for b in range(n_bus):
        mine = rng.choice(n_seg, 60, replace=False)
        for k in mine:
            for _ in range(per):
                bus.append(f"b{b:02d}"), seg.append(f"s{k}"), y.append(s[k] + g[b] + rng.normal(0, noise))
    return bus, seg, np.array(y), g


def test_noise_free_fleet_is_solved_exactly_and_anchored_to_the_median_bus():
    bus, seg, y, g = _fleet(noise=0.0)
    fit = fit_fleet_gains(bus, seg, y, bootstrap=0)
    assert np.allclose(fit.log_gain, g - np.median(g), atol=1e-9)
    assert np.median(fit.log_gain) == pytest.approx(0.0, abs=1e-12)
    anchored = fit_fleet_gains(bus, seg, y, bootstrap=0, anchor_buses=["b03", "b07"])
    assert np.allclose(anchored.log_gain, g - g[[3, 7]].mean(), atol=1e-9)


def _two_groups(noise=0.0, seed=1):
    """Two fleets that share no segment (an isolated route group), each its own true log gains and
    roads; y = s + g (+ pass noise). Returns also each group's true segment values s."""
    out_bus, out_seg, out_y, out_g, out_s = [], [], [], [], []
    # the main group's median bus reads 2 % low, the small group's 5 % high (their buses' own mechanics)
    for prefix, n_bus, level, sd in (("", 12, -0.02, seed), ("x", 4, 0.05, seed + 1)):
        bus, seg, y, g = _fleet(seed=sd, n_bus=n_bus, noise=noise)
        _, _, y0, _ = _fleet(seed=sd, n_bus=n_bus, noise=0.0)   # the same draws without the pass noise
        shift = level - np.median(g)
        out_bus += [prefix + b for b in bus]
        out_seg += [prefix + k for k in seg]
        out_y.append(y + shift)
        out_g.append(g + shift)
        out_s.append({prefix + k: v - g[int(b[1:])] for b, k, v in zip(bus, seg, y0)})
    return out_bus, out_seg, np.concatenate(out_y), np.concatenate(out_g), out_s[0], out_s[1]


def test_surveyed_segments_anchor_each_group_absolutely():
    bus, seg, y, g, s_a, s_b = _two_groups()
    plain = fit_fleet_gains(bus, seg, y, bootstrap=0)
    assert sorted(set(plain.group)) == [0, 1] and set(plain.anchored_by) == {"median"}
    order = np.argsort([b for b in dict.fromkeys(bus)])      # fit's bus order: sorted ids
    truth = g[order]
    # each group at its own median bus: off by that bus's reading, −2 % and +5 %
    assert np.allclose(plain.log_gain - truth, np.where(plain.group == 0, 0.02, -0.05), atol=1e-9)
    # a noise-free survey of two segments per group: every bus's absolute gain, exactly
    survey = {sid: float(np.exp(v)) for sid, v in list(s_a.items())[:2] + list(s_b.items())[:2]}
    fit = fit_fleet_gains(bus, seg, y, bootstrap=0, reference=survey)
    assert np.allclose(fit.log_gain, truth, atol=1e-9)
    assert set(fit.anchored_by) == {"reference"} and set(fit.reference_segments.tolist()) == {2}
    # the segment effects are the surveyed roads' log IRI
    eff = dict(zip(fit.segment_ids, fit.segment_effect))
    assert all(eff[sid] == pytest.approx(v, abs=1e-9) for sid, v in list(s_a.items()) + list(s_b.items()))
    # a group without a surveyed segment keeps its median bus; anchor buses take precedence
    only_b = fit_fleet_gains(bus, seg, y, bootstrap=0, reference=dict(list(survey.items())[2:]),
                             anchor_buses=["xb01"])
    by = dict(zip(only_b.bus_ids, only_b.anchored_by))
    assert by["b00"] == "median" and by["xb00"] == "buses"
    assert only_b.log_gain[only_b.bus_ids.index("xb01")] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="> 0"):
        fit_fleet_gains(bus, seg, y, bootstrap=0, reference={seg[0]: 0.0})


def test_a_noisy_survey_anchors_within_its_error_and_the_interval_carries_it():
    """Survey IRIs with 3 % error on 4 segments per group: the isolated group's level lands within
    ≈ 3 % / √4 · 3 of the truth, and its anchor SE is the median's of 4 such segments."""
    rng = np.random.default_rng(7)
    bus, seg, y, g, s_a, s_b = _two_groups(noise=0.05, seed=3)
    survey = {sid: float(np.exp(v + rng.normal(0, 0.03))) for sid, v in list(s_a.items())[:4] + list(s_b.items())[:4]}
    fit = fit_fleet_gains(bus, seg, y, bootstrap=100, seed=1, reference=survey, reference_rel_se=0.03)
    truth = g[np.argsort([b for b in dict.fromkeys(bus)])]
    err = fit.log_gain - truth
    assert np.max(np.abs(err)) < 0.06
    # 1.2533 · σ / √4, σ the surveyed segments' scatter about their group: the survey's 0.03 and the
    # segment effects' own noise (0.05 per pass over ≈ 20 passes: ≈ 0.01)
    assert np.all(fit.anchor_se == fit.anchor_se[0])
    assert 1.2533 * 0.02 / 2 < fit.anchor_se[0] < 1.2533 * 0.05 / 2
    inside = (fit.gain_ci_low <= np.exp(truth)) & (np.exp(truth) <= fit.gain_ci_high)
    assert inside.mean() >= 0.75


def test_gains_recovered_and_bootstrap_interval_covers():
    hits = n = 0
    for seed in range(4):
        bus, seg, y, g = _fleet(seed=seed)
        fit = fit_fleet_gains(bus, seg, y, bootstrap=100, seed=seed)
        truth = np.exp(g - np.median(g))
        assert np.max(np.abs(fit.gain / truth - 1)) < 0.03
        hits += int(np.sum((fit.gain_ci_low <= truth) & (truth <= fit.gain_ci_high)))
        n += truth.size
    assert hits / n >= 0.80          # nominal 95 %; the anchor's own noise is shared by all buses


def test_the_interval_holds_the_absolute_gain_with_the_anchors_uncertainty():
    """Against each bus's absolute gain (not its gain relative to the fleet's median bus): the median bus
    is no exact reference, and the interval carries that (fleet_gains module doc). Log gains uniform
    ±0.1: the median of 20 buses errs with SE 1 / (2 f(0) √n) = 0.1 / √20 = 0.022 (the plain-SD formula
    would say 0.016). The anchor's error is the whole fleet's, so a fleet is covered all or nothing."""
    hits = n = 0
    se = []
    for seed in range(12):
        bus, seg, y, g = _fleet(seed=seed)
        fit = fit_fleet_gains(bus, seg, y, bootstrap=50, seed=seed)
        assert np.all(fit.gain_ci_high / fit.gain >= np.exp(1.95 * fit.anchor_se))
        se.append(fit.anchor_se[0])
        truth = np.exp(g)
        hits += int(np.sum((fit.gain_ci_low <= truth) & (truth <= fit.gain_ci_high)))
        n += truth.size
    assert np.mean(se) == pytest.approx(0.1 / np.sqrt(20), rel=0.25)
    assert 0.80 <= hits / n <= 0.99, hits / n
    anchored = fit_fleet_gains(bus, seg, y, bootstrap=20, anchor_buses=["b03", "b07"])
    assert np.all(anchored.anchor_se == 0.0)      # anchor buses are taken as exact


def test_a_bus_that_shares_nothing_is_its_own_group():
    bus, seg, y, g = _fleet(noise=0.0)
    fit = fit_fleet_gains(bus + ["lonely"] * 3, seg + ["nowhere"] * 3, np.append(y, [1.0, 1.0, 1.0]), bootstrap=0)
    i = fit.bus_ids.index("lonely")
    assert fit.shared_segments[i] == 0 and fit.group[i] != 0 and fit.log_gain[i] == 0.0


def test_cusum_detects_a_step_and_keeps_quiet_on_steady_noise():
    rng = np.random.default_rng(3)
    steady = [cusum(rng.normal(0, 0.1, 3000), 0.1) for _ in range(20)]
    assert not any(d.alarm for d in steady)
    x = np.concatenate([rng.normal(0, 0.1, 400), rng.normal(np.log(1.3), 0.1, 200)])
    d = cusum(x, 0.1)
    assert d.alarm and d.direction == 1 and 400 <= d.alarm_index < 500 and abs(d.change_index - 400) <= 5
    assert cusum(-x, 0.1).direction == -1
