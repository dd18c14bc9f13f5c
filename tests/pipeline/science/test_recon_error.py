"""The reconstruction's shared per-segment error and the segment interval built on it, on fresh
simulated truth (an independent draw: other profiles, other buses, other speeds than the stored figures')."""

from __future__ import annotations

import numpy as np
import pytest

from busride.pipeline.passes.aggregate import segment_interval
from busride.pipeline.science.recon_error import (RECONSTRUCTION_SHARED_SE_REL, measure_reconstruction_shared_error,
                                                  reconstruction_shared_rel, simulate_segments)


def test_stored_figures_hold_on_an_independent_draw():
    got = measure_reconstruction_shared_error((50.0, 200.0), segments=30, seed=7)
    for L, m in got.items():
        # 30 segments: the RMS is known to ≈ ±13 % (1/√(2·30)), the stored figure to ≈ ±8 %
        assert m["shared"] == pytest.approx(RECONSTRUCTION_SHARED_SE_REL[L], rel=0.4), L
        assert m["shared"] < m["per_pass"]          # averaging passes removes part, not the shared part
    assert got[50.0]["shared"] > got[200.0]["shared"]


def test_the_segment_interval_covers_the_truth_90_percent_of_the_time_on_an_independent_draw():
    """Five passes per 100 m segment, each bus within ±5 % of the model: the 90 % interval of the
    map's rule holds the true IRI for 0.85–0.95 of segments (60 segments: ± 0.04 sampling error)."""
    segs = simulate_segments(100.0, segments=60, seed=11)
    hit = []
    for true, est, sig, _ in segs:
        _, lo, hi, _ = segment_interval(est, sig, "reconstruction", length_m=100.0)
        hit.append(lo <= true <= hi)
    assert len(segs) >= 55
    assert 0.82 <= float(np.mean(hit)) <= 0.98


def test_the_interval_holds_when_a_few_buses_drive_all_of_a_segment_s_passes():
    """A route's two buses drive all eight passes of a segment, so each bus's model error is in four
    of them: the measured shared error and the passes' scatter still hold the truth for 0.82–0.98
    of 60 segments (measured 0.93 on this draw) — for buses within ±5 % of the model."""
    segs = simulate_segments(100.0, segments=60, passes=8, buses=2, seed=13)
    hit = [lo <= true <= hi for true, est, sig, _ in segs
           for _, lo, hi, _ in [segment_interval(est, sig, "reconstruction", length_m=100.0)]]
    assert len(segs) >= 55 and 0.82 <= float(np.mean(hit)) <= 0.98


def test_interpolation_between_lengths():
    assert reconstruction_shared_rel(100.0) == pytest.approx(RECONSTRUCTION_SHARED_SE_REL[100.0])
    lo, hi = sorted((RECONSTRUCTION_SHARED_SE_REL[50.0], RECONSTRUCTION_SHARED_SE_REL[100.0]))
    assert lo < reconstruction_shared_rel(70.0) < hi
    assert reconstruction_shared_rel(5.0) == pytest.approx(RECONSTRUCTION_SHARED_SE_REL[25.0])      # clamped
    assert reconstruction_shared_rel(None) == reconstruction_shared_rel(float("nan")) == reconstruction_shared_rel(100.0)
