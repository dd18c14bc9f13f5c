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
