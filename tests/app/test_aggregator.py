"""The aggregator's fleet cross-calibration online: a synthetic fleet (24 buses, gains ±10 %, one +30 %
step) sent as pass batches over real Zenoh sessions; the cadence writes the per-bus table, raises the
drift alarm in the status, and the map equals an on-demand `calibrate_fleet` of the same passes.
(≈ 45 s on the loaded 2-core machine: 7 680 passes through the batch protocol and several cadence
runs; a smaller fleet would not hold a step with a warm-up before it and 100+ passes after.)"""

from __future__ import annotations

import numpy as np

from busride.app.aggregator import Aggregator
from busride.app.passbatch import PassPublisher
from busride.app.status import short_status
from busride.pipeline.passes.aggregate import Summarizer
from busride.pipeline.passes.fleet import calibrate_fleet
from busride.storage.segments import SegmentStore
from tests.app.test_passbatch import _session, _wait
from tests.conftest import free_tcp_port
from tests.fleet_synth import synthetic_fleet


def test_fleet_gains_at_a_cadence_equal_the_on_demand_run(tmp_path):
    passes, segs, truth, _ = synthetic_fleet(step_bus=5, step_at_pass=160, trips=8)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    agg_s, wrk_s = _session(listen=ep), _session(connect=ep)
    store = SegmentStore(tmp_path / "agg.sqlite")
    store.upsert_segments(segs)
    agg = pub = None
    try:
        agg = Aggregator(agg_s, store, min_passes=3, fleet_gains_s=2.0, fleet_bootstrap=50)
        pub = PassPublisher(wrk_s, "w1", resend_s=0.5)
        for i in range(0, len(passes), 2500):
            pub.publish(passes[i:i + 2500])
        assert pub.wait_confirmed(120.0), pub.counters
        assert _wait(lambda: store.pass_count() == len(passes), 60)
        runs = agg.fleet["runs"]
        assert _wait(lambda: agg.fleet["runs"] > runs, 60)      # a run that saw every pass
        assert agg.fleet["drift_alarms"] == ["bus005"]
        status = {"worker": "agg", "aggregator": dict(agg.counters, fleet=dict(agg.fleet))}
        assert short_status(status)["aggregator"]["drift_alarms"] == ["bus005"]
        rows = {b.bus_id: b for b in store.buses()}
        assert set(rows) == set(truth) and rows["bus005"].drift_alarm
        live = {a.segment_id: a.properties for a in store.aggregates()}
    finally:
        if pub is not None:
            pub.close()
        if agg is not None:
            agg.close()
        wrk_s.close()
        agg_s.close()
    # replay = live: the same passes into a fresh store, calibrated on demand → the same table and map
    other = SegmentStore(tmp_path / "replay.sqlite")
    other.upsert_segments(segs)
    other.upsert_passes(reversed(passes))
    calibrate_fleet(other, Summarizer(3), bootstrap=50)
    assert [(b.bus_id, b.gain, b.gain_ci_low, b.drift_at_ns) for b in other.buses()] == \
        [(b.bus_id, b.gain, b.gain_ci_low, b.drift_at_ns) for b in store.buses()]
    assert {a.segment_id: a.properties for a in other.aggregates()} == live
    other.close()
    store.close()


def test_the_cadence_anchors_to_a_profiler_survey(tmp_path):
    """``[aggregator] fleet_survey``: the cadence's gains tied to the surveyed segments (the fleet reads
    them 25 % low: every gain ÷ 1.25 of its median-anchored value), counted in the status."""
    import pytest

    passes, segs, truth, _ = synthetic_fleet(trips=6)
    survey = {}
    for sid in ("r0-4", "r3-11", "r6-20", "r1-7", "r5-30"):
        mine = [p.iri_m_per_km / truth[p.bus_id] for p in passes if p.segment_id == sid]
        survey[sid] = 1.25 * float(np.exp(np.mean(np.log(mine))))
    store = SegmentStore(tmp_path / "agg.sqlite")
    store.upsert_segments(segs)
    store.upsert_passes(passes)
    agg_s = _session(listen=f"tcp/127.0.0.1:{free_tcp_port()}")
    agg = Aggregator(agg_s, store, min_passes=3, fleet_gains_s=0.0, fleet_bootstrap=0, fleet_survey=survey)
    try:
        agg.calibrate_fleet()
        assert agg.fleet["anchored_to_survey"] == len(truth)
        for b in store.buses():
            assert b.gain == pytest.approx(truth[b.bus_id] / 1.25, rel=0.03), b.bus_id
    finally:
        agg.close()
        agg_s.close()
        store.close()
