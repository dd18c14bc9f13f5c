"""Segment entry/exit times against the ground truth of synthetic drives (real routes, real OSM)."""

from __future__ import annotations

import math

import numpy as np

from busride.pipeline.matching import Crossing, FleetMatcher
from busride.pipeline.matching.synth import make_trace
from tests.network_helpers import crossing_errors, path, run, singapore


def test_entry_exit_time_median_below_1s():
    net = singapore()
    errs, sig = [], []
    for i, rid in enumerate(["315-1", "317-1", "73-1"]):
        tr = make_trace(net, path(rid), sigma_m=7.0, outlier_frac=0.02, stops=((250, 25),), seed=30 + i)
        cr = run(FleetMatcher(net), "b", tr)
        errs.append(crossing_errors(cr, tr.crossings))
        sig += [c.sigma_enter_s for c in cr if c.complete]
    e = np.concatenate(errs)
    assert len(e) > 60
    assert np.median(e) <= 1.0, np.median(e)
    assert np.percentile(e, 75) <= 2.0
    # the stated uncertainty is of the right size: median σ within a factor 3 of the median error
    assert np.median(e) / 3 <= np.median(sig) <= 3 * max(np.median(e), 0.2)


def test_with_speed_and_sigma_10():
    net = singapore()
    tr = make_trace(net, path("317-1"), sigma_m=10.0, stops=((400, 40),), seed=41)
    cr = run(FleetMatcher(net, sigma_m=10.0), "b", tr, speed=True)
    e = crossing_errors(cr, tr.crossings)
    assert np.median(e) <= 1.0


def test_crossings_tile_the_path_in_time():
    """Consecutive complete crossings of one bus share their boundary time; fields are sane."""
    net = singapore()
    tr = make_trace(net, path("73-1"), sigma_m=6.0, seed=5)
    cr = run(FleetMatcher(net), "b", tr)
    assert cr and all(isinstance(c, Crossing) for c in cr)
    seg = net.segments()
    for a, b in zip(cr[:-1], cr[1:]):
        assert b.t_enter_s == a.t_exit_s  # one boundary, one time
    for c in cr:
        assert c.t_exit_s >= c.t_enter_s and c.sigma_enter_s >= 0 and c.sigma_exit_s >= 0
        assert c.segment_id in seg.index and c.bus_id == "b"
        if c.complete and c.n_fixes:
            assert 0 < c.gps_quality <= 1 and math.isfinite(c.rms_offset_m)
            if c.length_m >= 50:
                assert 2.0 < c.mean_speed_mps < 14.0  # the drive cruises at 10 m/s
    assert not cr[0].complete and not cr[-1].complete  # run starts and ends inside a segment
    assert sum(c.complete for c in cr) >= len(cr) - 2


def test_standstill_on_a_boundary_times_are_right():
    """A 40 s stop 3 m before a segment boundary: the exit is when the bus leaves the stop."""
    net = singapore()
    rp = path("317-1")
    b = next(a for _, a, _ in rp.segments if a > 500)
    tr = make_trace(net, rp, sigma_m=6.0, stops=((b - 3.0, 40.0),), seed=7)
    cr = run(FleetMatcher(net), "b", tr, speed=True)
    truth = [x for x in tr.crossings if abs(x[1] - np.interp(b, tr.true_s, tr.t_s)) < 60 and x[1] > 0]
    seg_after = min(truth, key=lambda x: abs(x[1] - (np.interp(b, tr.true_s[::1], tr.t_s))))
    got = [c for c in cr if c.segment_id == seg_after[0]]
    assert got
    assert abs(got[0].t_enter_s - seg_after[1]) <= 2.0


def test_few_crossings_off_the_route():
    """Crossings of segments the bus never drove (wrong road, bogus loops) stay rare."""
    net = singapore()
    counts = {False: [0, 0], True: [0, 0]}
    for rid in ["315-1", "317-1", "73-1", "136-1"]:
        rp = path(rid)
        on = {s for s, _, _ in rp.segments}
        tr = make_trace(net, rp, sigma_m=7.0, outlier_frac=0.02, stops=((300, 30), (700, 20)), dropouts=((120, 128),), seed=11)
        for aware in (False, True):
            m = FleetMatcher(net, route_aware=aware)
            if aware:
                m.set_route("b", rp)
            cr = run(m, "b", tr)
            counts[aware][0] += sum(c.segment_id not in on for c in cr)
            counts[aware][1] += len(cr)
    assert counts[False][0] / counts[False][1] <= 0.12, counts
    assert counts[True][0] / counts[True][1] <= 0.06, counts


def _fork(seg):
    """A section ``ps`` (≥ 60 m, one segment bin at its end) into a node with two other sections out of it."""
    for ps in np.argsort(-seg.sec_length):
        node = seg.sec_end[ps]
        outs = [int(x) for x in np.nonzero(seg.sec_start == node)[0] if x != seg.sec_reverse[ps] and seg.sec_length[x] > 60]
        if len(outs) >= 2 and seg.sec_start[ps] != node:
            return int(ps), int(node), outs[0], outs[1]
    raise AssertionError("no fork in the network")


def _feed(tr, t, sec, off, n=1):
    return tr.feed(np.array([0]), np.array([t]), np.array([sec]), np.array([off]), np.array([2.0]),
                   np.array([False]), n=n)


def test_boundary_at_a_fork_timed_before_the_branch_is_known():
    """`standing_at_node`: a bus decelerates along ps and stands 5 m past its end node, branch not
    known yet. The boundary at the node is timed at once — the exit of ps's last segment comes out
    then — and it is the pass the tracker gives when it is handed the branch position directly
    (and told the bus stands); when the branch comes, the run goes on on it as usual. A run that
    ends while the branch is unknown leaves no pass of an unknown segment."""
    from busride.pipeline.matching.crossings import CrossingTracker

    net = singapore()
    m = FleetMatcher(net)
    seg = m.seg
    ps, node, x, y = _fork(seg)
    L = float(seg.sec_length[ps])
    approach = [(0.0, L - 48.0), (1.0, L - 36.0), (2.0, L - 25.0), (3.0, L - 14.0), (4.0, L - 5.0)]
    after = [(26.0, 5.0, 22), (27.0, 12.0, 1), (28.0, 22.0, 1), (29.0, 34.0, 1), (30.0, 47.0, 1)]

    def tracker():
        t = CrossingTracker(seg, m.graph, 7.0)
        t.bus_names = ["b"]
        t.ensure(1)
        t.feed(np.array([0]), np.array([0.0]), np.array([ps]), np.array([L - 60.0]), np.array([2.0]), np.array([True]))
        for tt, o in approach:
            assert _feed(t, tt, ps, o) == []
        return t

    def drive_on(t, branch):
        out = []
        for tt, o, n in after:
            out += _feed(t, tt, branch, o, n)
        return out + t.end(0)

    # the way it was: the held position on the branch handed over, the tracker told the bus stands
    a = tracker()
    first_a = _feed(a, 5.0, x, 5.0) + a.standing(0)
    rest_a = drive_on(a, x)
    # the fork: the node timed with the best branch's offset, the branch handed over later
    b = tracker()
    first_b = b.standing_at_node(0, node, 5.0, 5.0)
    assert [c.segment_id for c in first_b] == [seg.seg_id[seg.sec_seg0[ps] + seg.sec_nbins[ps] - 1]]
    assert first_b == first_a and len(first_a) == 1
    assert 4.0 < first_b[0].t_exit_s < 5.0  # between the last moving fix and the standstill's first
    assert _feed(b, 5.0, x, 5.0) == []
    assert drive_on(b, x) == rest_a and rest_a[0].t_enter_s == first_a[0].t_exit_s
    # the other branch: the same pass before the node, then y's segment from the same boundary
    c = tracker()
    assert c.standing_at_node(0, node, 5.0, 5.0) == first_a
    _feed(c, 5.0, y, 5.0)
    rest_c = drive_on(c, y)
    assert rest_c[0].segment_id == seg.seg_id[seg.sec_seg0[y]] and rest_c[0].t_enter_s == first_a[0].t_exit_s
    assert rest_c[0].t_exit_s == 30.0  # (the run ends inside it)
    # the run ends before the branch is known: no pass of the waiting record
    d = tracker()
    d.standing_at_node(0, node, 5.0, 5.0)
    assert d.end(0) == [] and not d.fork
