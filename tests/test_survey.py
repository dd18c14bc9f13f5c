"""Survey mode: along-track segments of one recording, no map."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.matching.survey import along_track, survey_crossings
from pipeline.matching.synth import drive, make_trace
from tests.network_helpers import path, singapore


@pytest.fixture(scope="module")
def trip():
    net = singapore()
    rp = path("317-1")
    stops = ((400.0, 30.0), (900.0, 60.0))
    tr = make_trace(net, rp, sigma_m=7.0, outlier_frac=0.02, stops=stops, seed=2)
    tf, sf = drive(rp, 10.0, stops)
    return rp, tr, tf, sf


def _errors(cr, tf, sf, L=100.0):
    e = []
    for c in cr:
        if c.complete:
            k = int(c.segment_id.split(":")[-1])
            e.append(c.t_enter_s - tf[np.searchsorted(sf, k * L)])
    return np.abs(e)


def test_length_and_times_with_speed(trip):
    rp, tr, tf, sf = trip
    t, s, ok = along_track(tr.t_s, tr.lat, tr.lon, tr.speed)
    assert s[-1] == pytest.approx(rp.length_m, rel=0.01)
    assert (~ok).sum() >= 0.5 * tr.outlier.sum()  # most outliers removed
    cr = survey_crossings("trip1", tr.t_s, tr.lat, tr.lon, tr.speed)
    assert [c.segment_id for c in cr[:3]] == ["survey:trip1:0", "survey:trip1:1", "survey:trip1:2"]
    assert np.median(_errors(cr, tf, sf)) <= 1.0


def test_without_speed_standstill_adds_no_distance(trip):
    rp, tr, tf, sf = trip
    t, s, _ = along_track(tr.t_s, tr.lat, tr.lon)
    assert s[-1] == pytest.approx(rp.length_m, rel=0.04)
    # during the 60 s stop the along-track distance grows by less than 5 m
    stand = (tr.true_s > 899.9) & (tr.true_s < 900.1)
    ts = tr.t_s[stand]
    grow = np.interp(ts.max() - 6, t, s) - np.interp(ts.min() + 6, t, s)  # (window edges: 5 s)
    assert grow < 5.0, grow


def test_segments_cover_the_trip(trip):
    rp, tr, *_ = trip
    cr = survey_crossings("x", tr.t_s, tr.lat, tr.lon, tr.speed, segment_length=200.0)
    assert cr[0].t_enter_s == tr.t_s[0] and not cr[-1].complete
    assert all(a.t_exit_s == b.t_enter_s for a, b in zip(cr[:-1], cr[1:]))
    assert sum(c.length_m for c in cr) == pytest.approx(rp.length_m, rel=0.01)


def test_bad_input():
    with pytest.raises(ValueError, match="at least 2 fixes"):
        survey_crossings("x", [0.0], [1.3], [103.8])
    with pytest.raises(ValueError, match="timestamps must increase"):
        survey_crossings("x", [0.0, 2.0, 1.0], [1.3, 1.3, 1.3], [103.8, 103.8, 103.8])
    with pytest.raises(ValueError, match="segment length"):
        survey_crossings("x", [0.0, 1.0], [1.3, 1.3], [103.8, 103.8], segment_length=0)
