"""The fleet generator: determinism, ordering, rates, gravity, ground truth against the science core."""

import csv
import json
import threading

import numpy as np
import pytest

from busride.edge.sim.fleet import FleetSim
from busride.edge.sources.base import AccelChunk, GpsFix
from busride.pipeline.science.iri import iri_intervals
from busride.pipeline.science.wk import weight


def _key(r):
    if isinstance(r, AccelChunk):
        return ("a", r.bus_id, r.t0_ns, r.rate_hz, r.gravity_included, r.samples.tobytes())
    return ("g", r.bus_id, r.t_ns, r.lat_deg, r.lon_deg, r.alt_m, r.speed_mps, str(r.course_deg), r.hdop)


@pytest.fixture(scope="module")
def run():
    sim = FleetSim(n_buses=4, duration_s=150.0, seed=3, noise_mps2=0.0)
    recs = list(sim.records())
    return sim, recs


def test_same_seed_identical_records(run):
    _, recs = run
    again = list(FleetSim(n_buses=4, duration_s=150.0, seed=3, noise_mps2=0.0).records())
    assert [_key(r) for r in recs] == [_key(r) for r in again]
    other = list(FleetSim(n_buses=4, duration_s=150.0, seed=4, noise_mps2=0.0).records())
    assert [_key(r) for r in recs] != [_key(r) for r in other]


def test_pacing_does_not_change_records():
    a = list(FleetSim(n_buses=2, duration_s=3.0, seed=1).records())
    b = list(FleetSim(n_buses=2, duration_s=3.0, seed=1, time_scale=60.0).records())
    assert [_key(r) for r in a] == [_key(r) for r in b]


def test_per_bus_order_contiguous_chunks_and_counts(run):
    sim, recs = run
    for bus in sim.buses:
        acc = [r for r in recs if isinstance(r, AccelChunk) and r.bus_id == bus.bus_id]
        gps = [r for r in recs if isinstance(r, GpsFix) and r.bus_id == bus.bus_id]
        n = sum(r.samples.size for r in acc)
        assert n == 150 * 750
        t0 = np.array([r.t0_ns for r in acc])
        assert np.all(np.diff(t0) == 10**9)                     # 1 s chunks, back to back, bus clock
        assert all(r.samples.dtype == np.float32 and r.rate_hz == 750.0 for r in acc)
        tg = np.array([r.t_ns for r in gps])
        assert np.all(np.diff(tg) > 0) and len(gps) == bus.gps.t_true_s.size
        # GPS fixes 1 s apart on the drifting bus clock (dropouts aside)
        d = np.diff(tg)
        assert np.allclose(d[d < 1.5e9], 1e9 * (1 + bus.clock.drift), atol=2)


def test_fixes_near_the_bus_and_in_singapore(run):
    sim, recs = run
    fixes = [r for r in recs if isinstance(r, GpsFix)]
    lat = np.array([f.lat_deg for f in fixes])
    lon = np.array([f.lon_deg for f in fixes])
    assert 1.2 < lat.min() and lat.max() < 1.5 and 103.6 < lon.min() and lon.max() < 104.1
    err = np.concatenate([b.gps.err_m[~b.gps.outlier] for b in sim.buses])
    assert np.median(err) < 8.0


def test_truth_section_run_iri_equals_science_core_per_segment(run, tmp_path):
    """The former convention, kept as ``iri_section_run_m_per_km``: the golden car from the section's start."""
    sim, _ = run
    sim.write_truth(tmp_path)
    rows = list(csv.DictReader(open(tmp_path / "segments.csv")))
    assert len(rows) > 10
    for r in rows:
        sec = sim.network.sections[r["section_id"]]
        surf = sim.surface.section(sec.section_id, sec.length_m)
        a, b = float(r["chainage_from_m"]), float(r["chainage_to_m"])
        i0 = int(round(a / surf.dx_m))
        ref = iri_intervals(surf.elev_m, surf.dx_m, round(b - a, 6), start_index=i0).intervals[0]
        assert abs(ref.start_m - a) < 1e-6
        assert float(r["iri_section_run_m_per_km"]) == pytest.approx(ref.iri_m_per_km, rel=1e-5)
        assert 0.5 < float(r["iri_m_per_km"]) < 30.0


def test_truth_pass_iri_is_the_golden_car_run_on_through_the_junction(run, tmp_path):
    """A pass over a section's first segment, entered from another section: its true IRI is
    ``iri_intervals`` over the two sections' profiles concatenated (the road as the bus drove it),
    the car started 60 m before the junction; the segment's truth is the median of its passes."""
    sim, _ = run
    rows = sim.pass_rows()
    checked = 0
    for r in rows:
        bus = next(b for b in sim.buses if b.bus_id == r["bus_id"])
        it = bus.itinerary
        sec, seg = sim.network.segment(r["segment_id"])
        if seg.chainage_from_m != 0 or r["flags"]:
            continue
        k = next(i for i, pc in enumerate(it.pieces) if pc.section_id == sec.section_id
                 and abs(it.piece_start_s[i] - float(bus.profile.at(np.array([r["t_enter_s"]]))[0][0])) < 0.05)
        prev = it.pieces[k - 1] if k > 0 else None
        if prev is None or prev.c1 - prev.c0 < 61.0 or prev.section_id == sec.section_id:
            continue
        ps = sim.surface.section(prev.section_id, sim.network.sections[prev.section_id].length_m)
        cs = sim.surface.section(sec.section_id, sec.length_m)
        i1 = int(round(prev.c1 / ps.dx_m))
        i0 = i1 - int(round(60.0 / ps.dx_m))
        road = np.concatenate([ps.elev_m[i0:i1 + 1], cs.elev_m[1:]])      # both 0 at the junction
        ref = iri_intervals(road, cs.dx_m, round(seg.length_m, 6), start_index=i1 - i0).intervals[0]
        assert r["iri_m_per_km"] == pytest.approx(ref.iri_m_per_km, rel=2e-3)
        checked += 1
    assert checked >= 3
    sim.write_truth(tmp_path)
    segs = {s["segment_id"]: float(s["iri_m_per_km"]) for s in csv.DictReader(open(tmp_path / "segments.csv"))}
    by_seg: dict[str, list[float]] = {}
    for r in rows:
        if not r["flags"]:
            by_seg.setdefault(r["segment_id"], []).append(r["iri_m_per_km"])
    for sid, vals in by_seg.items():
        assert segs[sid] == pytest.approx(float(np.median(vals)), rel=1e-5)


def test_truth_bri_equals_one_shot_wk_of_the_records(run, tmp_path):
    """Noise-free run: the streaming truth BRI equals W_k (one-shot) RMS over the same samples."""
    sim, recs = run
    rows = sim.pass_rows()
    for b, bus in enumerate(sim.buses):
        x = np.concatenate([r.samples for r in recs if isinstance(r, AccelChunk) and r.bus_id == bus.bus_id]).astype(float)
        aw = weight(x, 750.0)
        mine = [r for r in rows if r["bus_id"] == bus.bus_id]
        assert len(mine) == len(bus.passes.segment_id) > 3
        for j, r in enumerate(mine):
            k0, k1 = bus.passes.k_enter[j], bus.passes.k_exit[j]
            ref = np.sqrt(np.mean(aw[k0:k1] ** 2))
            assert r["bri_m_s2"] == pytest.approx(ref, rel=1e-4)


def test_truth_files_columns_and_params(run, tmp_path):
    sim, _ = run
    sim.write_truth(tmp_path)
    for name in ("passes.csv", "segments.csv", "sections.csv", "buses.csv", "routes.json", "params.json"):
        assert (tmp_path / name).stat().st_size > 0
    p = json.load(open(tmp_path / "params.json"))
    assert p["params"]["seed"] == 3 and p["params"]["rate_hz"] == 750.0 and p["network"]["sections"] > 0
    hdr = open(tmp_path / "passes.csv").readline().strip().split(",")
    assert hdr[:5] == ["bus_id", "segment_id", "section_id", "t_enter_s", "t_exit_s"]
    # passes tile each bus's drive: exit of one = entry of the next
    rows = list(csv.DictReader(open(tmp_path / "passes.csv")))
    for bus in sim.buses:
        mine = [r for r in rows if r["bus_id"] == bus.bus_id]
        for a, b in zip(mine, mine[1:]):
            assert a["t_exit_ns"] == b["t_enter_ns"]
    # the truth of a rerun is byte-identical
    sim2 = FleetSim(n_buses=4, duration_s=150.0, seed=3, noise_mps2=0.0)
    sim2.write_truth(tmp_path / "again")
    for name in ("passes.csv", "segments.csv", "params.json"):
        assert (tmp_path / name).read_bytes() == (tmp_path / "again" / name).read_bytes()


def test_200hz_phone_like_rate_and_gravity():
    a = FleetSim(n_buses=2, duration_s=150.0, seed=8, noise_mps2=0.0)
    b = FleetSim(n_buses=2, duration_s=150.0, seed=8, rate_hz=200.0, noise_mps2=0.0, gravity=True)
    list(a.records())  # drive the 750 Hz fleet too: its pass_rows() are filled while it runs
    rb = list(b.records())
    acc_b = [r for r in rb if isinstance(r, AccelChunk)]
    assert all(r.rate_hz == 200.0 and r.samples.size == 200 and r.gravity_included for r in acc_b)
    x = np.concatenate([r.samples for r in acc_b])
    assert abs(x.mean() - 9.80665) < 0.01
    assert b.oversample == 2
    # same buses, same roads: the per-pass truth BRI agrees between the two rates
    pa = {(r["bus_id"], r["segment_id"]): r["bri_m_s2"] for r in a.pass_rows() if not r["flags"]}
    pb = {(r["bus_id"], r["segment_id"]): r["bri_m_s2"] for r in b.pass_rows() if not r["flags"]}
    common = sorted(set(pa) & set(pb))
    assert len(common) >= 4
    ratio = np.array([pb[k] / pa[k] for k in common])
    assert np.all(np.abs(ratio - 1) < 0.1)


def test_noise_level():
    sim = FleetSim(n_buses=1, duration_s=20.0, seed=2, noise_mps2=0.5)
    clean = FleetSim(n_buses=1, duration_s=20.0, seed=2, noise_mps2=0.0)
    x = np.concatenate([r.samples for r in sim.records() if isinstance(r, AccelChunk)])
    y = np.concatenate([r.samples for r in clean.records() if isinstance(r, AccelChunk)])
    assert abs(np.std(x - y) / 0.5 - 1) < 0.03


def test_stop_from_another_thread_ends_early():
    sim = FleetSim(n_buses=2, duration_s=3600.0, seed=1, time_scale=1.0)
    threading.Timer(0.5, sim.stop).start()
    n = sum(1 for _ in sim.records())
    assert n < 20


@pytest.mark.parametrize("kw, msg", [
    ({"n_buses": 0}, "--buses"), ({"duration_s": -1.0}, "--duration"), ({"rate_hz": 0.0}, "--rate"),
    ({"rate_hz": 333.3}, "--rate"), ({"noise_mps2": -1.0}, "noise"),
])
def test_bad_parameters_say_what(kw, msg):
    with pytest.raises(ValueError, match=msg):
        FleetSim(**kw)


def test_bad_time_scale():
    with pytest.raises(ValueError, match="time-scale"):
        FleetSim(duration_s=10.0, time_scale=-1.0)


def test_pipeline_matcher_recovers_the_truth_passes_from_the_simulated_gps():
    """Cross-check with `pipeline.matching`: the truth's segment ids and bus-clock entry times are
    what the pipeline sees from the GPS alone (same network object, same ids)."""
    from busride.pipeline.matching.matcher import FleetMatcher

    sim = FleetSim(n_buses=4, duration_s=300.0, seed=2)
    fixes = [r for r in sim.records() if isinstance(r, GpsFix)]
    e = sim.params.epoch_ns
    m = FleetMatcher(sim.network.source)
    cr = m.push([f.bus_id for f in fixes], [(f.t_ns - e) / 1e9 for f in fixes], [f.lat_deg for f in fixes],
                [f.lon_deg for f in fixes], [f.speed_mps for f in fixes], [f.hdop for f in fixes]) + m.flush()
    by = {}
    for c in cr:
        by.setdefault((c.bus_id, c.segment_id), []).append(c.t_enter_s)
    truth = [r for r in sim.pass_rows() if not r["flags"]]
    err = []
    for r in truth:
        te = (r["t_enter_ns"] - e) / 1e9
        ts = by.get((r["bus_id"], r["segment_id"]), [])
        if ts:
            err.append(min(abs(t - te) for t in ts))
    assert len(truth) > 40
    assert len(err) >= 0.9 * len(truth)
    assert np.median(err) < 1.0


def test_truth_after_a_stop_covers_what_was_generated(tmp_path):
    sim = FleetSim(n_buses=2, duration_s=600.0, seed=6)
    n = 0
    for _ in sim.records():
        n += 1
        if n == 400:
            sim.stop()
    sim.write_truth(tmp_path)
    p = json.load(open(tmp_path / "params.json"))
    assert p["complete"] is False and 0 < p["generated_s"] < 600
    rows = list(csv.DictReader(open(tmp_path / "passes.csv")))
    assert rows and max(float(r["t_exit_s"]) for r in rows) <= p["generated_s"] + 1.0


def test_gps_stays_on_the_true_track_across_layovers():
    """Issue 12: every fix lies within 6 σ of the bus's true position (its profile and itinerary at
    the fix's true time), except the flagged multipath outliers (within their 60 m + 6 σ). The demo's
    one-way LTA routes lay over at their termini; the GPS used to keep the fix of the few cm the bus
    crept before the trip end and then jump 1.5 km in one second onto the next trip's start."""
    from busride.app.demo import demo_routes, load_demo_network
    from busride.edge.sim.network import from_pipeline_network

    net = from_pipeline_network(load_demo_network())
    sim = FleetSim(net, demo_routes(net), n_buses=16, duration_s=1200.0, seed=1)
    p = sim.params.gps
    layovers = 0
    for b in sim.buses:
        tr = b.gps
        s, _ = b.profile.at(tr.t_true_s)
        x, y, _ = b.itinerary.position(s, net)
        err = np.hypot(tr.x_m - x, tr.y_m - y)
        assert err[~tr.outlier].max() < 6 * p.sigma_m, b.bus_id
        assert err[tr.outlier].max(initial=0.0) < p.outlier_m[1] + 6 * p.sigma_m, b.bus_id
        # and no step between consecutive fixes is faster than a bus (45 m/s) beyond twice the worst
        # error: a layover's terminus-to-start jump spans the whole layover (minutes, no fixes)
        step = np.hypot(np.diff(tr.x_m), np.diff(tr.y_m))
        assert (step <= 45.0 * np.diff(tr.t_true_s) + 2 * (p.outlier_m[1] + 6 * p.sigma_m)).all(), b.bus_id
        layovers += sum(e["kind"] == "layover" for e in b.profile.events)
    assert layovers >= 5  # the case this guards is actually exercised
