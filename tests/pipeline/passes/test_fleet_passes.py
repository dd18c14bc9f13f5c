"""Fleet cross-calibration on a real store: a synthetic fleet built directly as PassRecords
(24 buses, gains within ±10 %, one +30 % step): gains, CI, drift alarm, correction, map recomputed."""

from __future__ import annotations

import numpy as np
import pytest

from busride.pipeline.passes.aggregate import Summarizer
from busride.pipeline.passes.fleet import calibrate_fleet, gains_from_store
from busride.storage.segments import SegmentStore

from tests.fleet_synth import synthetic_fleet


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    passes, segs, truth, step_t = synthetic_fleet(step_bus=5, step_at_pass=300)
    st = SegmentStore(tmp_path_factory.mktemp("fleet") / "s.db")
    st.upsert_segments(segs)
    st.upsert_passes(passes)
    report = calibrate_fleet(st, Summarizer(3), bootstrap=100)
    yield st, report, truth, step_t, passes
    st.close()


def test_gains_recovered_within_3_percent(fleet):
    st, report, truth, _, _ = fleet
    rows = {b.bus_id: b for b in st.buses()}
    assert len(rows) == 24
    for b, g in truth.items():
        if b == "bus005":
            continue
        r = rows[b]
        assert r.shared_segments >= 50 and r.gain == pytest.approx(g, rel=0.03), b
        assert r.gain_ci_low <= r.gain <= r.gain_ci_high and r.gain_ci_high / r.gain_ci_low < 1.1
        assert not r.drift_alarm and r.health == ()


def test_the_step_is_alarmed_within_100_passes_and_corrected(fleet):
    st, report, truth, step_t, passes = fleet
    assert report.alarms == ["bus005"]                # and no false alarm on the 23 steady buses
    r = {b.bus_id: b for b in st.buses()}["bus005"]
    assert r.drift_alarm and r.drift_at_ns is not None
    mine = sorted(p.t_enter_ns for p in passes if p.bus_id == "bus005")
    assert abs(np.searchsorted(mine, r.drift_at_ns) - 300) <= 100
    assert r.gain == pytest.approx(truth["bus005"] * 1.3, rel=0.03)        # the post-change gain
    assert r.gain_before == pytest.approx(truth["bus005"], rel=0.03)


def test_the_map_is_recomputed_with_the_gains(fleet):
    st, _, truth, step_t, passes = fleet
    from busride.pipeline.passes.aggregate import aggregate_passes, finalize
    from busride.storage.segments import PassRecord
    from dataclasses import replace

    # independent path: divide every pass by its TRUE gain, aggregate without any correction
    def true_gain(p: PassRecord) -> float:
        return truth[p.bus_id] * (1.3 if p.bus_id == "bus005" and p.t_enter_ns >= step_t else 1.0)
    ideal = {sid: finalize(a)["iri_m_per_km"] for sid, a in
             aggregate_passes(replace(p, iri_m_per_km=p.iri_m_per_km / true_gain(p)) for p in passes).items()}
    raw = {sid: finalize(a)["iri_m_per_km"] for sid, a in aggregate_passes(passes).items()}
    got = {a.segment_id: a.properties for a in st.aggregates()}
    assert all(a["gain_corrected"] for a in got.values())
    err = np.array([got[s]["iri_m_per_km"] / ideal[s] - 1 for s in ideal])
    err_raw = np.array([raw[s] / ideal[s] - 1 for s in ideal])
    assert np.median(np.abs(err)) < 0.01 < np.median(np.abs(err_raw))
    assert set(gains_from_store(st)) == set(truth)
    # the stored passes keep their raw values (replay = live: the correction lives in the per-bus table)
    assert sorted(p.iri_m_per_km for p in st.passes()) == sorted(p.iri_m_per_km for p in passes)


def test_health_flags_against_the_fleet(tmp_path):
    from dataclasses import replace

    passes, segs, truth, _ = synthetic_fleet(trips=8, noisy_bus=7, seed=2)
    # bus009: a third of its passes with acceleration gaps; everyone: 15 % poor GPS (the routes', not a bus's)
    passes = [replace(p, flags=("accel_gap",)) if p.bus_id == "bus009" and i % 3 == 0 else
              replace(p, flags=("poor_gps",)) if i % 7 == 0 else p for i, p in enumerate(passes)]
    st = SegmentStore(tmp_path / "h.db")
    st.upsert_segments(segs)
    st.upsert_passes(passes)
    calibrate_fleet(st, bootstrap=0)
    health = {b.bus_id: b.health for b in st.buses()}
    assert health["bus009"] == ("dropouts",) and health["bus007"] == ("noisy",)
    assert all(h == () for b, h in health.items() if b not in ("bus007", "bus009"))
    st.close()


def test_calibrate_fleet_and_export_buses_commands(tmp_path, cli):
    """Real processes: `busride calibrate fleet --store DB`, then `busride export buses` in CSV and JSON
    with exactly the issue's fields; bad input is one clear error."""
    import csv
    import io
    import json

    from busride.pipeline.passes.exports import column_names

    passes, segs, truth, step_t = synthetic_fleet(step_bus=5, step_at_pass=200, trips=9)
    db = tmp_path / "f.db"
    with SegmentStore(db) as st:
        st.upsert_segments(segs)
        st.upsert_passes(passes)
    r = cli("calibrate", "fleet", "--store", str(db), "--bootstrap", "50", "--format", "json", check=True)
    out = json.loads(r.stdout)
    assert out["drift_alarms"] == ["bus005"] and out["segments_recomputed"] == len(segs)
    assert "drift alarm: bus bus005 reads higher" in r.stderr           # the log line
    fields = ["bus_id", "gain", "gain_ci_low", "gain_ci_high", "passes", "shared_segments", "drift_alarm", "drift_at",
              "health"]
    assert column_names("buses") == fields
    rows = list(csv.DictReader(io.StringIO(cli("export", "buses", "--store", str(db), check=True).stdout)))
    assert list(rows[0]) == fields and len(rows) == 24
    by = {r["bus_id"]: r for r in rows}
    assert by["bus005"]["drift_alarm"] == "true" and by["bus005"]["drift_at"].endswith("Z")
    assert by["bus001"]["drift_alarm"] == "false" and by["bus001"]["drift_at"] == "" and by["bus001"]["health"] == ""
    assert float(by["bus001"]["gain"]) == pytest.approx(truth["bus001"], rel=0.03)
    js = json.loads(cli("export", "buses", "--store", str(db), "--format", "json", check=True).stdout)["buses"]
    assert [list(b) for b in js] == [fields] * 24
    b5 = next(b for b in js if b["bus_id"] == "bus005")
    assert b5["drift_alarm"] is True and b5["health"] == [] and isinstance(b5["passes"], int)
    # on-demand anchoring to chosen buses (e.g. field-calibrated ones): their mean gain is 1
    cli("calibrate", "fleet", "--store", str(db), "--bootstrap", "0", "--anchor", "bus001,bus002", check=True)
    with SegmentStore(db) as st:
        g = {b.bus_id: b.gain for b in st.buses()}
    assert np.exp((np.log(g["bus001"]) + np.log(g["bus002"])) / 2) == pytest.approx(1.0, abs=1e-9)
    bad = cli("calibrate", "fleet", "--store", str(db), "--anchor", "nobus")
    assert bad.returncode == 2 and "--anchor: no passes of nobus" in bad.stderr
    bad = cli("calibrate", "fleet")
    assert bad.returncode == 2 and "needs --store" in bad.stderr


def test_calibrate_fleet_survey_anchors_the_gains_to_the_surveyed_segments(tmp_path, cli):
    """`busride calibrate fleet --survey FILE`: the fleet reads every road 25 % low against a profiler
    survey of five segments, so every gain comes out ÷ 1.25 of its median-anchored value (the
    fleet's whole level tied to the survey); a survey the store never drove, or a bad IRI, is one
    clear error."""
    import json

    passes, segs, truth, _ = synthetic_fleet(trips=9)
    db = tmp_path / "f.db"
    with SegmentStore(db) as st:
        st.upsert_segments(segs)
        st.upsert_passes(passes)
    # the surveyed IRI: each segment's passes with the true gains divided out (independent of the fit), × 1.25
    sids = [f"r{r}-{k}" for r in (0, 3, 6) for k in (4, 11)][:5]
    rows = ["segment_id,iri_m_per_km"]
    for sid in sids:
        mine = [p.iri_m_per_km / truth[p.bus_id] for p in passes if p.segment_id == sid]
        rows.append(f"{sid},{1.25 * float(np.exp(np.mean(np.log(mine)))):.5f}")
    survey = tmp_path / "survey.csv"
    survey.write_text("\n".join(rows) + "\n")
    r = cli("calibrate", "fleet", "--store", str(db), "--bootstrap", "20", "--survey", str(survey), "--format", "json",
            check=True)
    out = json.loads(r.stdout)
    assert set(out["anchored_by"].values()) == {"reference"}
    g = {b["bus_id"]: b["gain"] for b in out["buses"]}
    for b, t in truth.items():
        assert g[b] == pytest.approx(t / 1.25, rel=0.03), b
    text = cli("calibrate", "fleet", "--store", str(db), "--bootstrap", "0", "--survey", str(survey), check=True).stdout
    assert "anchored to the survey's segments: bus000" in text
    other = tmp_path / "other.csv"
    other.write_text("segment_id,iri_m_per_km\nnowhere-1,3.0\n")
    bad = cli("calibrate", "fleet", "--store", str(db), "--survey", str(other))
    assert bad.returncode == 2 and "none of its 1 segments has a usable pass" in bad.stderr
    other.write_text("segment_id,iri_m_per_km\nr0-4,-2\n")
    bad = cli("calibrate", "fleet", "--store", str(db), "--survey", str(other))
    assert bad.returncode == 2 and "iri_m_per_km" in bad.stderr and "line 2" in bad.stderr


def test_a_writer_picks_up_a_table_another_process_wrote(tmp_path):
    from busride.pipeline.passes.fleet import GainsWatch
    from busride.storage.segments import BusRecord

    db = tmp_path / "w.db"
    writer, other = SegmentStore(db), SegmentStore(db)
    summ = Summarizer(3)
    now = [0.0]
    watch = GainsWatch(writer, summ, every_s=30.0, clock=lambda: now[0])
    other.replace_buses([BusRecord("bus001", 1.1, 1.05, 1.15, 100, 40)])   # e.g. `busride calibrate fleet`
    assert not watch.refresh() and summ.gains == {}                        # not yet due
    now[0] = 31.0
    assert watch.refresh() and summ.gains["bus001"].gain == 1.1
    now[0] = 62.0
    assert not watch.refresh()                                             # unchanged table: nothing to do
    writer.close()
    other.close()
