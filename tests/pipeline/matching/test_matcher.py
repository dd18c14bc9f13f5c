"""Online HMM matching on synthetic 1 Hz traces along real LTA routes over the real Singapore OSM
extract: accuracy, route-aware mode, standstill, outliers, gaps, determinism, fleet vectorisation."""

from __future__ import annotations

import numpy as np
import pytest

from busride.pipeline.matching import FleetMatcher, route_path
from busride.pipeline.matching.synth import make_trace
from tests.network_helpers import on_route_fraction, path, run, singapore

ROUTES = ["315-1", "317-1", "73-1", "136-1"]


def test_route_paths_follow_the_lta_lines():
    net = singapore()
    from scipy.spatial import cKDTree
    from busride.pipeline.network.geom import densify

    for rid in ROUTES:
        rp = path(rid)
        assert rp.length_m > 800
        line = cKDTree(densify(net.route_xy(rid), 2.0)[0])
        d, _ = line.query(densify(rp.xy, 5.0)[0])
        assert np.median(d) < 10.0, rid  # OSM centre lines vs LTA lines: a few metres apart
        # the path is connected: consecutive legs meet end-to-start
        seg = net.segments()
        for (s0, _, b0), (s1, a1, _) in zip(rp.legs[:-1], rp.legs[1:]):
            if s0 != s1:
                assert seg.sec_end[s0] == seg.sec_start[s1] and a1 == 0.0 and b0 == pytest.approx(seg.sec_length[s0])


def test_on_route_fraction():
    """σ 7 m, 2 % outliers (60–250 m), a dropout, two stops, on four real routes: pooled on-route
    fraction ≥ 0.97 (route-aware ≥ 0.99), no route below 0.94."""
    net = singapore()
    n_plain = n_aware = n = 0
    for rid in ROUTES:
        rp = path(rid)
        tr = make_trace(net, rp, sigma_m=7.0, outlier_frac=0.02, stops=((300, 30), (700, 20)), dropouts=((120, 128),), seed=11)
        m = FleetMatcher(net, keep_matched=True, route_aware=False)
        run(m, "b", tr)
        mt = m.pop_matched()
        f = on_route_fraction(mt, rp)
        assert f >= 0.94, (rid, f)
        ma = FleetMatcher(net, keep_matched=True, route_aware=True)
        ma.set_route("b", rp)
        run(ma, "b", tr)
        mta = ma.pop_matched()
        fa = on_route_fraction(mta, rp)
        assert fa >= 0.98, (rid, fa)
        n_plain += f * len(mt.t_s)
        n_aware += fa * len(mta.t_s)
        n += len(mt.t_s)
    assert n_plain / n >= 0.97, n_plain / n
    assert n_aware / n >= 0.99, n_aware / n


def test_sigma_10_with_hdop():
    net, rp = singapore(), path("317-1")
    tr = make_trace(net, rp, sigma_m=10.0, outlier_frac=0.03, seed=5)
    m = FleetMatcher(net, keep_matched=True)
    m.push(["b"] * len(tr.t_s), tr.t_s, tr.lat, tr.lon, hdop=np.full(len(tr.t_s), 2.0))
    m.flush()
    assert on_route_fraction(m.pop_matched(), rp) >= 0.97


def test_standstill_no_spurious_changes():
    """60 s at a stop with σ = 8 m jitter: the matched segment never changes while standing."""
    net, rp = singapore(), path("73-1")
    stop_at = 550.0
    tr = make_trace(net, rp, sigma_m=8.0, stops=((stop_at, 60.0),), seed=3)
    standing = np.abs(tr.true_s - stop_at) < 0.01
    assert standing.sum() >= 55
    for speed in (False, True):
        m = FleetMatcher(net, keep_matched=True)
        run(m, "b", tr, speed=speed)
        mt = m.pop_matched()
        ts = np.interp(mt.t_s, tr.t_s, tr.true_s)
        during = np.abs(ts - stop_at) < 0.01
        segs = mt.segment[during]
        assert len(segs) >= 1
        assert len(np.unique(segs)) == 1, (speed, np.unique(segs))


def test_same_trace_twice_same_ids():
    net, rp = singapore(), path("315-1")
    tr = make_trace(net, rp, sigma_m=7.0, outlier_frac=0.02, seed=8)
    a = run(FleetMatcher(net), "b", tr)
    b = run(FleetMatcher(net), "b", tr)
    assert [(c.segment_id, c.t_enter_s, c.t_exit_s) for c in a] == [(c.segment_id, c.t_enter_s, c.t_exit_s) for c in b]
    assert len(a) > 10


def test_fleet_vectorised_equals_one_by_one():
    """Ten buses pushed together, fix by fix, give exactly what each bus gives alone."""
    net = singapore()
    traces = [make_trace(net, path(r), sigma_m=7.0, outlier_frac=0.01, seed=20 + i, t0=float(i))
              for i, r in enumerate(ROUTES * 2)]
    alone = {}
    for i, tr in enumerate(traces):
        alone[f"bus{i}"] = sorted((c.segment_id, c.t_enter_s) for c in run(FleetMatcher(net), f"bus{i}", tr))
    fm = FleetMatcher(net)
    T = max(len(tr.t_s) for tr in traces)
    got: list = []
    for k in range(T):
        ids, t, la, lo = [], [], [], []
        for i, tr in enumerate(traces):
            if k < len(tr.t_s):
                ids.append(f"bus{i}")
                t.append(tr.t_s[k])
                la.append(tr.lat[k])
                lo.append(tr.lon[k])
        got += fm.push(ids, np.array(t), np.array(la), np.array(lo))
    got += fm.flush()
    for bus, want in alone.items():
        assert sorted((c.segment_id, c.t_enter_s) for c in got if c.bus_id == bus) == want


def test_gap_splits_and_resumes():
    net, rp = singapore(), path("317-1")
    tr = make_trace(net, rp, sigma_m=6.0, dropouts=((100, 160),), seed=4)  # 60 s without fixes
    m = FleetMatcher(net, keep_matched=True)
    cr = run(m, "b", tr)
    assert m.stats["gaps"] == 1
    mt = m.pop_matched()
    assert mt.run_start.sum() == 2  # two runs
    # the crossing spanning the gap is incomplete, and matching resumes on the route after it
    after = mt.t_s > 170
    assert np.isin(mt.section[after], rp.all_sections).mean() > 0.97
    t_gap = [c for c in cr if c.t_exit_s <= 101 and c.t_exit_s >= 95 and not c.complete]
    assert t_gap, "the segment open when the gap began must be closed as incomplete"


def test_outliers_are_skipped():
    net, rp = singapore(), path("73-1")
    tr = make_trace(net, rp, sigma_m=6.0, outlier_frac=0.08, seed=9)
    m = FleetMatcher(net, keep_matched=True)
    run(m, "b", tr)
    assert m.stats["outliers"] >= 0.5 * tr.outlier.sum()
    assert on_route_fraction(m.pop_matched(), rp) >= 0.97


def test_uturn_onto_twin():
    """Drive 250 m along a two-way road, turn round mid-block, drive back: both directions matched."""
    net = singapore()
    seg = net.segments()
    s = int(np.argmax(np.where(seg.sec_reverse >= 0, seg.sec_length, 0)))
    r = int(seg.sec_reverse[s])
    L = float(seg.sec_length[s])
    assert L > 200
    xy, cum = seg.section_xy(s), seg.section_cum(s)
    rng = np.random.default_rng(1)
    out_s = np.arange(5.0, 0.8 * L, 8.0)
    back = out_s[::-1]
    ch = np.r_[out_s, back]
    p = np.column_stack([np.interp(ch, cum, xy[:, 0]), np.interp(ch, cum, xy[:, 1])]) + rng.normal(0, 4.0, (len(ch), 2))
    ll = net.to_lonlat(p[:, 0], p[:, 1])
    m = FleetMatcher(net, keep_matched=True)
    m.push(["u"] * len(ch), np.arange(len(ch), dtype=float), ll[:, 1], ll[:, 0])
    m.flush()
    mt = m.pop_matched()
    first, last = mt.section[: len(out_s) // 2], mt.section[-len(out_s) // 2:]
    assert (first == s).mean() > 0.9 and (last == r).mean() > 0.9


def test_bad_push_arguments():
    net = singapore()
    m = FleetMatcher(net)
    with pytest.raises(ValueError, match="2 bus ids for 3 fixes"):
        m.push(["a", "b"], [1.0, 2.0, 3.0], [1.36] * 3, [103.86] * 3)
    with pytest.raises(TypeError, match="unknown matcher option"):
        FleetMatcher(net, sigma=3)
    with pytest.raises(TypeError, match="expected a RoutePath"):
        m.set_route("a", "gtfs:335612")  # a route id: match it first with route_path
    with pytest.raises(KeyError):
        route_path(net, "no-such-route")
    # NaN fixes are counted as outliers, never crash
    m.push(["a"], [1.0], [np.nan], [103.86])
    assert m.stats["outliers"] == 1


def test_loop_twice_round_a_block():
    """A bus circling the same block twice: every segment of the loop is crossed twice."""
    from busride.pipeline.matching import path_from_sections

    net = singapore()
    seg = net.segments()
    m0 = FleetMatcher(net)
    loop = None
    for s in np.argsort(-seg.sec_length):
        back = m0.graph.path_sections(int(seg.sec_end[s]), int(seg.sec_start[s]))
        if back and int(seg.sec_reverse[s]) not in back:
            cyc = [int(s)] + back
            L = sum(seg.sec_length[x] for x in cyc)
            if 400 < L < 1500 and len(set(cyc)) == len(cyc):
                loop = cyc
                break
    assert loop is not None
    rp = path_from_sections(seg, loop + loop)
    tr = make_trace(net, rp, sigma_m=6.0, seed=2)
    m = FleetMatcher(net, keep_matched=True)
    cr = run(m, "b", tr)
    assert on_route_fraction(m.pop_matched(), rp) >= 0.97
    once = [sid for sid, _, _ in rp.segments[: len(rp.segments) // 2]]
    for sid in once[1:-1]:  # (the first and last are where the drive starts and ends)
        assert sum(c.segment_id == sid and c.complete for c in cr) == 2, sid


def test_coquimbo_gtfs_route():
    """The other real network: Coquimbo links + the LISERCO GTFS shape."""
    from busride.pipeline.matching import route_path
    from busride.pipeline.network import load_network
    from tests.conftest import FIXTURES

    net = load_network([FIXTURES / "coquimbo/links_cut.geojson", FIXTURES / "coquimbo/gtfs_coquimbo_cut.zip"])
    rp = route_path(net, "gtfs:335612")
    assert rp.length_m > 2000
    tr = make_trace(net, rp, sigma_m=8.0, outlier_frac=0.02, stops=((800, 30),), seed=6)
    m = FleetMatcher(net, keep_matched=True)
    run(m, "b", tr)
    assert on_route_fraction(m.pop_matched(), rp) >= 0.97


def test_route_path_edges_and_segments_tile_the_route():
    rp = path("317-1")
    for items in (rp.edges, rp.segments):
        starts = np.array([a for _, a, _ in items])
        ends = np.array([b for *_, b in items])
        assert starts[0] == pytest.approx(0.0, abs=1e-6) and ends[-1] == pytest.approx(rp.length_m, rel=1e-9)
        assert np.allclose(starts[1:], ends[:-1], atol=1e-6)
    net = singapore()
    # the point at an edge's mid-chainage lies on that edge's geometry

    for e, a, b in rp.edges[::7]:
        p = rp.point_at((a + b) / 2)[0]
        exy = net.edge_xy(e)
        d = np.min(np.hypot(*(np.vstack([np.linspace(exy[i], exy[i + 1], 400) for i in range(len(exy) - 1)]) - p).T))
        assert d < 0.5
    assert rp.segment_at([0.0])[0] == rp.segments[0][0]


def _push_one_by_one(m, bus, tr):
    """Crossings with the time of the fix whose push returned them."""
    out = []
    for k in range(len(tr.t_s)):
        out += [(c, float(tr.t_s[k])) for c in m.push(bus, tr.t_s[k], tr.lat[k], tr.lon[k])]
    return out + [(c, float(tr.t_s[-1])) for c in m.flush(bus)]


def _truth_error(c, tr) -> float:
    """A crossing's larger end error (s) against the nearest true pass of its segment; inf for a
    segment the bus did not pass."""
    return min((max(abs(a - c.t_enter_s), abs(b - c.t_exit_s)) for sid, a, b in tr.crossings if sid == c.segment_id),
               default=np.inf)


def test_stop_just_after_a_segment_end_is_decided_in_seconds():
    """Stops of 40 s just past segment ends: every pass comes out within a few seconds of its
    exit (the stop is decided after hold_decide_s), not after the dwell as with a lag counted in
    fixes only (hold_decide_s = 0, converge_margin = 0). With the stop placed by its first fix
    (hold_average_fixes = 0) they are the same passes with the same times as the late decision,
    with or without the decisions by convergence; placed by the mean of its fixes (the default)
    the passes' errors against the simulator's truth are no larger (sorted, one by one), and one
    stop that its first fix put past a boundary is before it, as the truth has it (exit at
    departure: 39.6 → 3.5 s off)."""
    net, rp = singapore(), path("73-1")
    free = make_trace(net, rp, sigma_m=5.0, seed=11)
    bounds = [float(np.interp(t_exit, free.t_s, free.true_s)) for _, _, t_exit in free.crossings[3:12:3]]
    tr = make_trace(net, rp, sigma_m=5.0, stops=tuple((b + 15.0, 40.0) for b in bounds), seed=12)
    res = {}
    for hold, conv, avg in ((3.0, 10.0, 0), (3.0, 0.0, 0), (0.0, 0.0, 0), (3.0, 10.0, 4)):
        got = _push_one_by_one(FleetMatcher(net, hold_decide_s=hold, converge_margin=conv, hold_average_fixes=avg), "b", tr)
        delay = [at - c.t_exit_s for c, at in got[:-3]]  # (the last ones come out at the end of the trace)
        res[hold, conv, avg] = (max(delay), sorted((c.segment_id, c.t_enter_s, c.t_exit_s, c.complete) for c, _ in got),
                                sorted(_truth_error(c, tr) for c, _ in got))
    for rule in ((3.0, 10.0, 0), (3.0, 0.0, 0), (3.0, 10.0, 4)):
        assert res[rule][0] <= 8.0, (rule, res[rule][0])
    for rule in ((3.0, 10.0, 0), (3.0, 0.0, 0)):
        assert res[rule][1] == res[0.0, 0.0, 0][1] and len(res[rule][1]) >= 15  # the same passes, only sooner
    assert res[0.0, 0.0, 0][0] >= 40.0, res[0.0, 0.0, 0][0]  # counted in fixes, the lag waits for the bus to move on
    avg_err, late_err = np.array(res[3.0, 10.0, 4][2]), np.array(res[0.0, 0.0, 0][2])
    assert len(avg_err) == len(late_err) and np.all(avg_err <= late_err + 0.05), (avg_err, late_err)
    assert avg_err.max() < 5.0 < late_err.max()


def test_flush_all_equals_bus_by_bus():
    """flush() (vectorised over buses) gives exactly the crossings of flush(bus) for each bus, in that order."""
    net = singapore()
    traces = [make_trace(net, path(r), sigma_m=7.0, outlier_frac=0.01, stops=((300.0, 15.0),), seed=40 + i)
              for i, r in enumerate(ROUTES * 2)]
    outs = []
    for together in (True, False):
        m = FleetMatcher(net)
        for k in range(50):  # stop mid-route, with pending decisions, open segments, some buses standing
            ids = [f"bus{i}" for i, tr in enumerate(traces) if k < len(tr.t_s)]
            m.push(ids, [traces[int(b[3:])].t_s[k] for b in ids], [traces[int(b[3:])].lat[k] for b in ids],
                   [traces[int(b[3:])].lon[k] for b in ids])
        outs.append(m.flush() if together else [c for i in range(len(traces)) for c in m.flush(f"bus{i}")])
        assert m.flush() == []
    assert outs[0] == outs[1] and len(outs[0]) >= len(traces)


def _fork_stops(rp, seg, past_m: float, spacing_m: float = 250.0) -> list[float]:
    """Route chainages ``past_m`` beyond the junction nodes of the route where it could also take
    another branch (two or more sections out of the node besides the way back), ≥ spacing apart."""
    out, acc = [], 0.0
    for (s0, a0, b0), (s1, a1, _) in zip(rp.legs[:-1], rp.legs[1:]):
        acc += b0 - a0
        node = seg.sec_end[s0]
        if s1 == s0 or a1 != 0.0 or seg.sec_start[s1] != node:
            continue
        out_of_node = np.nonzero(seg.sec_start == node)[0]
        if len(set(out_of_node.tolist()) - {int(seg.sec_reverse[s0])}) >= 2 and (not out or acc - out[-1] > spacing_m):
            out.append(acc)
    return [s + past_m for s in out if 200.0 < s < rp.length_m - 200.0]


def test_stops_just_past_forks_give_the_same_passes_sooner():
    """Buses standing 6 or 12 m past junctions with several branches are often ambiguous between
    them while they stand (no heading), so their stops cannot be decided. What every branch agrees
    on is decided after hold_decide_s (`_decide_fork`: the steps before the paths part; the
    boundary at the node where the bus crossed it as it stopped): with the stop placed by its first
    fix (hold_average_fixes = 0), fewer passes come out more than 10 s after their exit, and they
    are the same passes with the same times as when the matcher waits for each bus to move on
    (hold_decide_s = 0, converge_margin = 0). Placed by the mean of its fixes (the default; the
    decisive test retried at every held fix), fewer still are late, and against the simulator's
    truth more passes are right (both ends within 2 s) and none more is on a wrong segment
    (measured: late 40 / 26 / 10, wrong or off 16 / 16 / 12 of 266 / 266 / 263). Fixes with speed
    and hdop, as the pipeline stage pushes them."""
    net = singapore()
    seg = net.segments()
    res = {}
    for hold, avg in ((3.0, 0), (0.0, 0), (3.0, 4)):
        got, err = [], []
        for rid in ("315-1", "317-1"):
            rp = path(rid)
            for past in (6.0, 12.0):
                stops = tuple((s, 40.0) for s in _fork_stops(rp, seg, past))
                assert len(stops) >= 3
                tr = make_trace(net, rp, sigma_m=5.0, stops=stops, seed=21)
                m = FleetMatcher(net, hold_decide_s=hold, converge_margin=10.0 if hold else 0.0, hold_average_fixes=avg)
                bus = f"{rid}/{past}"
                new = []
                for k in range(len(tr.t_s)):
                    new += [(c, float(tr.t_s[k])) for c in m.push(bus, tr.t_s[k], tr.lat[k], tr.lon[k],
                                                                  speed=tr.speed[k], hdop=0.9)]
                got += new
                err += [_truth_error(c, tr) for c, _ in new]
        late = sum(at - c.t_exit_s > 10.0 for c, at in got)
        e = np.array(err)
        res[hold, avg] = (late, sorted((c.bus_id, c.segment_id, c.t_enter_s, c.t_exit_s, c.complete) for c, _ in got),
                          int((e <= 2.0).sum()), int(np.isinf(e).sum()))
    assert res[0.0, 0][0] >= 40 and res[3.0, 0][0] <= 0.75 * res[0.0, 0][0], (res[3.0, 0][0], res[0.0, 0][0])
    assert res[3.0, 0][1] == res[0.0, 0][1] and len(res[3.0, 0][1]) >= 200  # the same passes, only sooner
    assert res[3.0, 4][0] < res[3.0, 0][0]
    assert res[3.0, 4][2] >= res[0.0, 0][2] and res[3.0, 4][3] <= res[0.0, 0][3], (res[3.0, 4][2:], res[0.0, 0][2:])


def test_converged_decisions_are_the_fixed_lags_sooner():
    """Where the paths of every candidate within converge_margin nats of the best have merged,
    the steps up to there are decided at once instead of `lag` fixes later (`_decide_converged`):
    the same passes with the same times as the fixed lag alone (converge_margin = 0), emitted
    sooner. Noisy traces with stops, fixes with speed and hdop, as the pipeline stage pushes them."""
    net, seg = singapore(), singapore().segments()
    res = {}
    for margin in (10.0, 0.0):
        got = []
        for rid in ("73-1", "315-1", "317-1"):
            rp = path(rid)
            tr = make_trace(net, rp, sigma_m=6.0, stops=tuple((s, 20.0) for s in _fork_stops(rp, seg, 9.0)), seed=5)
            m = FleetMatcher(net, converge_margin=margin)
            for k in range(len(tr.t_s)):
                got += [(c, float(tr.t_s[k])) for c in m.push(rid, tr.t_s[k], tr.lat[k], tr.lon[k],
                                                              speed=tr.speed[k], hdop=0.9)]
        delay = np.array([at - c.t_exit_s for c, at in got])
        res[margin] = (float(np.median(delay)), sorted((c.bus_id, c.segment_id, c.t_enter_s, c.t_exit_s, c.complete)
                                                       for c, _ in got))
    assert res[10.0][1] == res[0.0][1] and len(res[0.0][1]) >= 100  # the same passes, bit for bit …
    assert res[10.0][0] <= res[0.0][0] - 2.0, (res[10.0][0], res[0.0][0])  # … sooner (lag 4 fixes → 1)


def test_convergence_over_every_candidate_is_the_offline_viterbi():
    """With an infinite margin the early decision is exact (Šrámek et al. 2007): every later best
    path runs through a candidate of the newest step, so once all their paths have merged the
    merged part can never change. Decided positions then equal those of the whole trace's Viterbi
    (a lag longer than the trace), position by position; a small finite margin does not."""
    net, rp = singapore(), path("315-1")
    tr = make_trace(net, rp, sigma_m=15.0, seed=8)  # noisy: the short lag gets some positions wrong

    def decided(**kw):
        m = FleetMatcher(net, hold_decide_s=0.0, keep_matched=True, **kw)
        for k in range(len(tr.t_s)):
            m.push("b", tr.t_s[k], tr.lat[k], tr.lon[k])
        m.flush()
        d = m.pop_matched()
        return list(zip(d.t_s.tolist(), d.section.tolist(), d.offset_m.tolist()))

    offline = decided(lag=len(tr.t_s) + 1, converge_margin=0.0)
    exact = decided(lag=60, converge_margin=np.inf)
    loose = decided(lag=60, converge_margin=1.0)
    assert len(offline) >= 120 and exact == offline
    assert loose != offline  # (the comparison can tell them apart)
