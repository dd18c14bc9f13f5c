"""The ratio estimator's shared per-segment error: the stored figures re-measured on fresh simulated truth."""

from __future__ import annotations

import pytest

from busride.pipeline.science.estimator_error import RATIO_SHARED_SE_REL, measure_ratio_shared_error, shared_error_rel


def test_stored_figures_hold_on_an_independent_draw():
    got = measure_ratio_shared_error(profiles=60, seed=7)
    for L, m in got.items():
        assert m["shared"] == pytest.approx(RATIO_SHARED_SE_REL[L], rel=0.25), L
        assert m["shared"] < m["per_pass"]           # averaging speeds removes part, not the shared part
    # shorter segments carry a larger shared error (≈ L^-0.6 measured)
    assert got[25.0]["shared"] > got[100.0]["shared"] > got[200.0]["shared"]


def test_interpolation_between_lengths():
    assert shared_error_rel(100.0) == pytest.approx(RATIO_SHARED_SE_REL[100.0])
    assert RATIO_SHARED_SE_REL[100.0] < shared_error_rel(70.0) < RATIO_SHARED_SE_REL[50.0]
    assert shared_error_rel(5.0) == pytest.approx(RATIO_SHARED_SE_REL[25.0])      # clamped
    assert shared_error_rel(None) == shared_error_rel(100.0)
    with pytest.raises(ValueError):
        shared_error_rel(100.0, "spectral")


def test_realistic_population_figure_holds_on_an_independent_draw():
    """docs/calibration.md §Segment intervals: the realistic city's roads (w 1.8–3.0) and seat (1 m ahead
    of the rear axle on 5.9 m) share 0.085 at 100 m (400 profiles, seed 0); re-measured on 60 others."""
    got = measure_ratio_shared_error((100.0,), profiles=60, seed=7, waviness_range=(1.8, 3.0), seat_ahead_m=1.0,
                                     wheelbase_m=5.9)[100.0]
    assert got["shared"] == pytest.approx(0.085, rel=0.25)
    assert got["shared"] < got["per_pass"]
