"""busride.app.accuracy against values computed by hand on a tiny synthetic truth folder and a real
SQLite segment store: which segments are compared, median/p90 |error|, bias, Spearman, LTA class
agreement, the re-estimate through another table, the oracle from the truth's passes, the report."""

from __future__ import annotations

import csv
import math

import pytest

from busride.app import accuracy
from busride.pipeline.science.calibration import CalibrationTable
from busride.storage.segments import PassRecord, SegmentRecord, SegmentStore

# segment → true IRI (m/km). F's truth is NaN (not known: dropped), G is never mapped.
TRUTH = {"A": 2.0, "B": 3.0, "C": 4.0, "D": 5.0, "E": 8.0, "F": float("nan"), "G": 3.0, "K": 3.0, "L": 4.0}
# segment → what the map reports. K has too few passes, L no estimate (null in the store's JSON),
# H is not in the truth: none of them is compared.
MAPPED = {
    "A": {"iri_m_per_km": 2.2, "passes": 5, "measured": True},   # +10 %  good / good
    "B": {"iri_m_per_km": 2.7, "passes": 6, "measured": True},   # −10 %  average / average
    "C": {"iri_m_per_km": 5.0, "passes": 5, "measured": True},   # +25 %  marginal / poor (4.5 ≤ 5.0 < 6)
    "D": {"iri_m_per_km": 4.5, "passes": 9, "measured": True},   # −10 %  poor / poor (4.5 is poor's lower edge)
    "E": {"iri_m_per_km": 6.4, "passes": 5, "measured": True},   # −20 %  bad / bad
    "K": {"iri_m_per_km": 3.0, "passes": 4, "measured": False},
    "L": {"iri_m_per_km": None, "passes": 7, "measured": False},
    "H": {"iri_m_per_km": 3.0, "passes": 8, "measured": True},
}


def _write_csv(path, header, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        w.writerows(rows)


@pytest.fixture
def truth_dir(tmp_path):
    d = tmp_path / "truth"
    d.mkdir()
    _write_csv(d / "segments.csv", ["segment_id", "road_class", "iri_m_per_km"],
               [[s, "primary", "nan" if math.isnan(v) else v] for s, v in TRUTH.items()])
    return d


def test_read_truth_skips_unknown_iri(truth_dir):
    truth = accuracy.read_truth_segments(truth_dir)
    assert truth == {s: v for s, v in TRUTH.items() if s != "F"}


def test_compare_hand_computed(truth_dir):
    truth = accuracy.read_truth_segments(truth_dir)
    r = accuracy.compare(MAPPED, truth, calibration="test table", min_passes=5)
    # seen: all 8 have passes; measured: ≥ 5 usable passes and an IRI (A–E, H); compared: measured with a truth
    assert (r.segments_truth, r.segments_seen, r.segments_measured, r.segments_compared, r.min_passes) == (8, 8, 6, 5, 5)
    assert [row["segment_id"] for row in r.rows] == ["A", "B", "C", "D", "E"]
    # relative errors +0.10, −0.10, +0.25, −0.10, −0.20
    assert [row["rel_error"] for row in r.rows] == pytest.approx([0.10, -0.10, 0.25, -0.10, -0.20])
    # |err| sorted 0.10 0.10 0.10 0.20 0.25: median 0.10; p90 (linear, numpy's default) at
    # position 0.9·4 = 3.6: 0.20 + 0.6·(0.25 − 0.20) = 0.23
    assert r.median_abs_rel_error == pytest.approx(0.10)
    assert r.p90_abs_rel_error == pytest.approx(0.23)
    # signed, sorted −0.20 −0.10 −0.10 +0.10 +0.25: the map reads low by a median 10 %
    assert r.median_rel_bias == pytest.approx(-0.10)
    # ranks of the map 1 2 4 3 5 against 1 2 3 4 5: Σd² = 2, ρ = 1 − 6·2 / (5·(5² − 1)) = 0.9
    assert r.spearman_rho == pytest.approx(0.9)
    # LTA classes agree on A, B, D, E, not on C: 4 / 5
    assert [(row["lta_true"], row["lta_map"]) for row in r.rows] == [
        ("good", "good"), ("average", "average"), ("marginal", "poor"), ("poor", "poor"), ("bad", "bad")]
    assert r.lta_class_agreement == pytest.approx(0.8)
    assert "rows" not in r.summary() and r.summary()["spearman_rho"] == pytest.approx(0.9)


def test_compare_too_few_segments():
    two = accuracy.compare({"A": MAPPED["A"], "B": MAPPED["B"]}, {"A": 2.0, "B": 3.0}, calibration="x", min_passes=5)
    assert two.segments_compared == 2 and math.isnan(two.spearman_rho)   # no rank correlation of 2 points
    assert two.median_abs_rel_error == pytest.approx(0.10)
    none = accuracy.compare(MAPPED, {"G": 3.0}, calibration="x", min_passes=5)
    assert none.segments_compared == 0 and none.rows == []
    for v in (none.median_abs_rel_error, none.p90_abs_rel_error, none.median_rel_bias, none.spearman_rho,
              none.lta_class_agreement):
        assert math.isnan(v)


# b1 = 0.1 at 20 km/h, 0.2 at 40 km/h (0.15 at 30 by interpolation); refused below 20 km/h
TABLE = CalibrationTable(speeds_kmh=(20, 40), b1=(0.1, 0.2), r2=(0.9, 0.9))
T0 = 1_767_600_000 * 10**9


def _store_and_truth(tmp_path, truth_dir):
    """Segment A (100 m, true 2.0): four usable passes at 40 km/h whose reconstruction reads 2.0,
    2.2, 1.8, 2.1 and whose BRI 0.44 reads 2.2 through TABLE; a fifth pass with no reconstruction
    and a sixth with no simulator pass are left out of every row. Segment C (60 m, true 4.0):
    three passes, reconstruction 5.0, BRI 0.8 (ratio 4.0). Segment B: two passes (too few)."""
    def p(seg, k, recon, bri=0.44, speed=40.0, flags=()):
        t = T0 + k * 20 * 10**9
        return PassRecord(seg, f"bus{k}", t, t + 9 * 10**9, "12m", speed, 0.0, 1.0, 1.0, 0.1, bri, 0.5, recon, 0.1, "", "",
                          tuple(flags), bri / 0.2, 0.1 * bri / 0.2, recon, 0.05 * recon if math.isfinite(recon) else recon,
                          "reconstruction")
    passes = [p("A", 0, 2.0), p("A", 1, 2.2), p("A", 2, 1.8), p("A", 3, 2.1), p("A", 4, float("nan")), p("A", 5, 2.0),
              p("A", 6, 9.0, flags=("stop_inside",)),
              p("C", 7, 5.0, bri=0.8), p("C", 8, 5.0, bri=0.8), p("C", 9, 5.0, bri=0.8),
              p("B", 10, 3.0), p("B", 11, 3.0)]
    truth_rows = []
    for q in passes:
        if q.bus_id == "bus5":
            continue   # the matcher's pass with no simulator pass (e.g. a GPS detour)
        # the simulator's times differ from the matcher's by 0.4 s; its true BRI is 0.40 (A), 0.8 (C)
        truth_rows.append([q.bus_id, q.segment_id, q.t_enter_ns + 4 * 10**8, q.t_exit_ns + 4 * 10**8, "40", "0",
                           "0.40" if q.segment_id == "A" else "0.80", ""])
    _write_csv(truth_dir / "passes.csv", ["bus_id", "segment_id", "t_enter_ns", "t_exit_ns", "speed_kmh", "speed_sd_kmh",
                                          "bri_m_s2", "flags"], truth_rows)
    _write_csv(truth_dir / "segments.csv", ["segment_id", "iri_m_per_km"], [["A", 2.0], ["B", 3.0], ["C", 4.0]])
    st = SegmentStore(tmp_path / "segments.sqlite")
    st.upsert_segments([SegmentRecord("A", length_m=100.0), SegmentRecord("B", length_m=100.0),
                        SegmentRecord("C", length_m=60.0)])
    st.upsert_passes(passes)
    return st


def test_every_row_on_the_same_segments_and_passes(tmp_path, truth_dir):
    from busride.pipeline.passes.aggregate import _z
    from busride.pipeline.science.recon_error import reconstruction_shared_rel
    with _store_and_truth(tmp_path, truth_dir) as st:
        cmp = accuracy.estimator_comparison(st, truth_dir, TABLE, min_passes=3)
    assert cmp["segments_compared"] == 2 and [r["segment_id"] for r in cmp["segments"]] == ["A", "C"]
    assert cmp["passes_compared"] == 7 and cmp["usable_passes"] == 11
    (tmp_path / "again").mkdir()
    with _store_and_truth(tmp_path / "again", truth_dir) as st:   # a surveyed segment is the reference: not compared
        surveyed = accuracy.estimator_comparison(st, truth_dir, TABLE, min_passes=3, exclude={"A"})
        rep = accuracy.map_report(st, truth_dir, min_passes=3, exclude={"A"})
    assert [r["segment_id"] for r in surveyed["segments"]] == ["C"] and surveyed["segments_surveyed_excluded"] == 1
    assert "A" not in {row["segment_id"] for row in rep.rows}
    assert cmp["passes_left_out"] == {"no_reconstruction": 1, "no_truth_pass": 1}
    a, c = cmp["segments"]
    # A: reconstruction median of 2.0 2.2 1.8 2.1 = 2.05; ratio 0.44/0.2 = 2.2 (TABLE and Table 8's b1(40) = 0.14: 3.14);
    # oracle: the true BRI 0.40 / 0.2 = 2.0 (exact)
    assert a["reconstruction"]["iri_m_per_km"] == pytest.approx(2.05)
    assert a["ratio_model"]["iri_m_per_km"] == pytest.approx(2.2)
    assert a["ratio_table8"]["iri_m_per_km"] == pytest.approx(0.44 / 0.14)
    assert a["oracle_true_bri"]["iri_m_per_km"] == pytest.approx(2.0)
    # its 90 % interval, in log IRI: MAD of (−0.05, 0.15, −0.25, 0.05) = 0.1 → s = 0.1483, SE = 1.2533·s/2, relative
    # to 2.05; the reconstruction's shared error measured for 100 m stays
    half = _z(0.90) * math.hypot(1.2533 * 0.1 / 0.6744897501960817 / 2 / 2.05, reconstruction_shared_rel(100.0))
    assert (a["reconstruction"]["lo90"], a["reconstruction"]["hi90"]) == (pytest.approx(2.05 * math.exp(-half)),
                                                                          pytest.approx(2.05 * math.exp(half)))
    e = cmp["estimators"]
    # errors: reconstruction +2.5 % (A), +25 % (C); ratio_model +10 %, 0 %; oracle 0 %, 0 %
    assert e["reconstruction"]["median_abs_err"] == pytest.approx((0.025 + 0.25) / 2)
    assert e["ratio_model"]["median_abs_err"] == pytest.approx(0.05)
    assert e["oracle_true_bri"]["median_abs_err"] == pytest.approx(0.0, abs=1e-12)
    assert e["oracle_true_bri"]["interval_coverage_90"] == 1.0
    # C's reconstruction interval (5.0 · exp(± 1.645 · the 60 m shared error)) misses 4.0; A's holds 2.0
    assert e["reconstruction"]["interval_coverage_90"] == 0.5
    assert all(v["segments"] == 2 for v in e.values())
    assert cmp["strata"]["length_lt_80m"]["segments"] == 1 and cmp["strata"]["length_ge_80m"]["segments"] == 1
    assert cmp["strata"]["length_lt_80m"]["estimators"]["reconstruction"]["median_abs_err"] == pytest.approx(0.25)
    assert cmp["strata"]["passes_lt_5"]["segments"] == 2


def test_the_rows_divide_each_bus_s_fleet_gain_out_as_the_map_does(tmp_path, truth_dir):
    """bus0 reads 25 % high (gain 1.25): its reconstruction, BRI and ratio are divided by it; bus1 has a
    drift step after its pass (gain_before 0.5 applies to it, 2.0 after); the oracle's true BRI is not."""
    from busride.storage.segments.model import BusRecord
    with _store_and_truth(tmp_path, truth_dir) as st:
        plain = accuracy.estimator_comparison(st, truth_dir, TABLE, min_passes=3)
        st.replace_buses([BusRecord("bus0", gain=1.25, updated_at=1.0),
                          BusRecord("bus1", gain=2.0, drift_alarm=True, drift_at_ns=T0 + 10**12, gain_before=0.5,
                                    updated_at=1.0)])
        cmp = accuracy.estimator_comparison(st, truth_dir, TABLE, min_passes=3)
    a0, a = plain["segments"][0], cmp["segments"][0]
    # A's reconstruction passes 2.0/1.25, 2.2/0.5, 1.8, 2.1 → median of 1.6, 4.4, 1.8, 2.1 = 1.95
    assert a0["reconstruction"]["iri_m_per_km"] == pytest.approx(2.05)
    assert a["reconstruction"]["iri_m_per_km"] == pytest.approx(1.95)
    # the ratio: BRI 0.44 / gain through TABLE (2.2 / 1.25 = 1.76, 2.2 / 0.5 = 4.4, 2.2, 2.2): median 2.2 still,
    # but the passes now scatter (they agreed exactly before), so its interval widens
    assert a["ratio_model"]["iri_m_per_km"] == pytest.approx(2.2)
    assert a["ratio_model"]["hi90"] > a0["ratio_model"]["hi90"] * 1.01
    assert a["oracle_true_bri"]["iri_m_per_km"] == a0["oracle_true_bri"]["iri_m_per_km"] == pytest.approx(2.0)


def test_without_a_table_the_oracle_uses_each_passs_own_b1(tmp_path, truth_dir):
    with _store_and_truth(tmp_path, truth_dir) as st:
        cmp = accuracy.estimator_comparison(st, truth_dir, None, min_passes=3)
        text, obj, _ = accuracy.accuracy_outputs(st, truth_dir, None, min_passes=3)
    a = cmp["segments"][0]
    assert a["ratio_model"]["iri_m_per_km"] == pytest.approx(2.2)        # the stored ratio
    assert a["oracle_true_bri"]["iri_m_per_km"] == pytest.approx(2.0)    # 0.40 × (2.2 / 0.44)
    assert set(obj["estimators"]) == {"reconstruction", "ratio_model", "ratio_table8", "oracle_true_bri"}
    assert obj["segments_compared"] == 2 and obj["map"]["min_passes"] == 3
    for row in obj["estimators"].values():
        assert {"median_abs_err", "p90_abs_err", "segments", "interval_coverage_90"} <= set(row)
    lines = text.splitlines()
    assert "the same 7 passes in every row" in lines[0]
    assert [ln.split()[0] for ln in lines[4:8]] == ["reconstruction", "ratio_model", "ratio_table8", "oracle_true_bri"]
