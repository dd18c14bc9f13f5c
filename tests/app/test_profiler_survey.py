"""The demo's simulated profiler survey: which segments it surveys (per group of buses, ≥ 80 m, with
passes), what it reads (the truth × e^N(0, rel_se)), seeded, and the file `calibrate --survey` reads."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from busride.app.profiler_survey import simulate_survey, write_survey
from busride.storage.segments import PassRecord, SegmentRecord, SegmentStore

T0 = 1_800_000_000 * 10**9


def _pass(seg: str, bus: str, k: int) -> PassRecord:
    t = T0 + k * 20 * 10**9
    return PassRecord(seg, bus, t, t + 10 * 10**9, "default", 30.0, 2.0, 1.0, 1.0, 0.2, 0.3, 0.3, 3.0, 0.3, "", "", ())


@pytest.fixture
def city(tmp_path):
    """Two groups of buses on their own roads: group 0 on a0…a39, group 1 on b0…b39; every fifth
    segment 60 m (too short to survey); a9 and b9 have one pass only (too few)."""
    segs, passes, truth = [], [], {}
    for road in "ab":
        for k in range(40):
            sid = f"{road}{k}"
            segs.append(SegmentRecord(sid, length_m=60.0 if k % 5 == 0 else 100.0))
            truth[sid] = 1.5 + 0.1 * k
            for j, bus in enumerate((f"{road}-bus1", f"{road}-bus2")):
                if k == 9 and j == 1:
                    continue
                passes.append(_pass(sid, bus, k * 2 + j))
    st = SegmentStore(tmp_path / "s.db")
    st.upsert_segments(segs)
    st.upsert_passes(passes)
    d = tmp_path / "truth"
    d.mkdir()
    with open(d / "segments.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["segment_id", "iri_m_per_km"])
        w.writerows(truth.items())
    groups = {"a-bus1": 0, "a-bus2": 0, "b-bus1": 1, "b-bus2": 1}
    yield st, d, groups, truth
    st.close()


def test_n_segments_per_group_long_enough_and_driven(city):
    st, d, groups, truth = city
    s = simulate_survey(st, d, groups, 4, seed=3, rel_se=0.0)
    assert sum(sid.startswith("a") for sid in s) == 4 and sum(sid.startswith("b") for sid in s) == 4
    assert all(int(sid[1:]) % 5 != 0 and sid[1:] != "9" for sid in s)      # ≥ 80 m, ≥ 2 passes
    assert s == {sid: pytest.approx(truth[sid], rel=1e-12) for sid in s}    # rel_se 0: the truth itself
    assert simulate_survey(st, d, groups, 4, seed=3, rel_se=0.0) == s      # seeded
    assert simulate_survey(st, d, groups, 4, seed=4, rel_se=0.0) != s
    assert len(simulate_survey(st, d, groups, 100, seed=3)) == 2 * 31      # at most what qualifies


def test_the_survey_reads_the_truth_within_its_error(city, tmp_path):
    st, d, groups, truth = city
    s = simulate_survey(st, d, groups, 100, seed=1, rel_se=0.05)
    err = np.log([v / truth[sid] for sid, v in s.items()])
    assert abs(err.mean()) < 0.03 and 0.03 < err.std() < 0.07             # 62 draws of N(0, 0.05)
    write_survey(tmp_path / "out" / "survey.csv", s)
    with open(tmp_path / "out" / "survey.csv", newline="") as fh:
        back = {r["segment_id"]: float(r["iri_m_per_km"]) for r in csv.DictReader(fh)}
    assert back == {sid: pytest.approx(v, abs=1e-4) for sid, v in s.items()}
