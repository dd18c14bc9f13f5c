"""Fleet gains and drift alarms scored against a simulator-style truth/buses.csv."""

from __future__ import annotations

import csv

from busride.app.fleet_accuracy import fleet_report, format_fleet_report
from busride.pipeline.passes.fleet import calibrate_fleet
from busride.storage.segments import SegmentStore
from tests.fleet_synth import synthetic_fleet


def test_gains_and_alarms_against_truth(tmp_path):
    passes, segs, truth, step_t = synthetic_fleet(step_bus=5, step_at_pass=250, trips=9)
    st = SegmentStore(tmp_path / "s.db")
    st.upsert_segments(segs)
    st.upsert_passes(passes)
    truth_dir = tmp_path / "truth"
    truth_dir.mkdir()
    assert fleet_report(st, truth_dir) is None                      # no truth file: no report
    with (truth_dir / "buses.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["bus_id", "route", "gain", "drift_at_s", "drift_factor"])
        for b, g in sorted(truth.items()):   # absolute gains (the fleet's median is not 1): the report normalises
            w.writerow([b, "r", 1.04 * g, 1234.0 if b == "bus005" else "", 1.3 if b == "bus005" else ""])
    calibrate_fleet(st, bootstrap=0)
    r = fleet_report(st, truth_dir)
    assert r["buses_compared"] == 24 and r["detected"] == ["bus005"] and not r["false_alarms"] and not r["missed"]
    assert r["steady_median_abs_err"] < 0.01 and r["steady_worst_abs_err"] < 0.03
    assert abs(r["drifting_err"]["bus005"]) < 0.03                 # its post-change gain
    text = format_fleet_report(r)
    assert "1 of 1 drifting bus(es) alarmed" in text and "0 false alarm(s)" in text
    st.close()


def test_gains_of_two_unlinked_groups_are_scored_within_each_group(tmp_path):
    """Two sub-fleets sharing no segment: each group is anchored to its own median bus (its level
    against the other is unknown by construction), so the like-for-like error is per group."""
    from dataclasses import replace

    a_passes, segs_a, truth_a, _ = synthetic_fleet(n_bus=12, n_routes=4, trips=8, seed=1)
    b_passes, segs_b, truth_b, _ = synthetic_fleet(n_bus=12, n_routes=4, trips=8, seed=2)
    rename = {f"bus{i:03d}": f"bus{100 + i:03d}" for i in range(12)}
    b_passes = [replace(p, bus_id=rename[p.bus_id], segment_id="x" + p.segment_id, iri_m_per_km=p.iri_m_per_km * 1.08)
                for p in b_passes]
    st = SegmentStore(tmp_path / "s.db")
    st.upsert_segments(segs_a + [replace(s, segment_id="x" + s.segment_id) for s in segs_b])
    st.upsert_passes(a_passes + b_passes)
    calibrate_fleet(st, bootstrap=0)
    truth_dir = tmp_path / "truth"
    truth_dir.mkdir()
    with (truth_dir / "buses.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["bus_id", "gain", "drift_at_s", "drift_factor"])
        for b, g in sorted(truth_a.items()):
            w.writerow([b, g, "", ""])
        for b, g in sorted(truth_b.items()):
            w.writerow([rename[b], 1.08 * g, "", ""])   # group B reads 8 % higher: invisible to the fit
    r = fleet_report(st, truth_dir)
    assert r["groups"] == 2 and r["buses_compared"] == 24
    assert r["steady_worst_abs_err"] > 0.03                                  # across groups: the 8 % offset
    assert r["steady_median_abs_err_per_group"] < 0.01 and r["steady_worst_abs_err_per_group"] < 0.03
    assert "within each of the 2 linked group(s)" in format_fleet_report(r)
    st.close()
