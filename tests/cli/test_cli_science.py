"""The science commands as a user runs them: every contract field and every error path."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from busride.pipeline.science.iri import iri_intervals
from busride.pipeline.science.profile_io import read_profile


@pytest.fixture(scope="module")
def profile(tmp_path_factory):
    """A 250 m class-B profile with a pothole, written by the CLI itself."""
    from tests.conftest import run_cli
    path = tmp_path_factory.mktemp("prof") / "b.csv"
    proc = run_cli("profile", "generate", "--class", "B", "--length", "250", "--dx", "0.025", "--seed", "3",
                   "--defect", "pothole@120:depth=0.05,length=0.6", "--out", str(path), check=True)
    assert "wrote" in proc.stderr and "class B" in proc.stderr
    return path


def _json(proc):
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_profile_generate_writes_a_readable_profile_with_the_defect(profile, cli, tmp_path):
    prof = read_profile(profile)
    assert prof.dx_m == pytest.approx(0.025) and prof.length_m == pytest.approx(250.0)
    plain = tmp_path / "plain.csv"
    cli("profile", "generate", "--class", "B", "--length", "250", "--dx", "0.025", "--seed", "3", "--out", str(plain), check=True)
    diff = prof.elevation_m - read_profile(plain).elevation_m
    x = prof.distance_m
    assert diff.min() == pytest.approx(-0.05) and np.all(diff[np.abs(x - 120) > 0.31] == 0)


def test_generate_by_gd_and_waviness(cli, tmp_path):
    out = tmp_path / "g.txt"
    proc = cli("profile", "generate", "--gd-n0", "300e-6", "--waviness", "2.5", "--length", "50", "--dx", "0.05",
               "--seed", "9", "--out", str(out), check=True)
    assert "class C" in proc.stderr
    assert read_profile(out).elevation_m.size == 1001


def test_iri_json_contract(profile, cli):
    out = _json(cli("iri", str(profile), "--format", "json"))
    assert set(out) >= {"intervals", "overall_iri_m_per_km"}
    assert [(iv["start_m"], iv["end_m"]) for iv in out["intervals"]] == [(0, 100), (100, 200), (200, 250)]
    assert set(out["intervals"][0]) == {"start_m", "end_m", "iri_m_per_km"}
    prof = read_profile(profile)
    ref = iri_intervals(prof.elevation_m, prof.dx_m)
    assert out["overall_iri_m_per_km"] == pytest.approx(ref.overall_iri_m_per_km)
    assert out["intervals"][1]["iri_m_per_km"] > out["intervals"][0]["iri_m_per_km"]   # the pothole


def test_iri_start_interval_and_csv_and_text(profile, cli):
    proc = cli("iri", str(profile), "--start", "30", "--interval", "50", "--format", "csv")
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(proc.stdout.splitlines()))
    assert list(rows[0]) == ["start_m", "end_m", "iri_m_per_km"]
    assert [(float(r["start_m"]), float(r["end_m"])) for r in rows][:2] == [(30, 80), (80, 130)]
    assert float(rows[-1]["end_m"]) == 250.0 and float(rows[-1]["start_m"]) == 230.0
    text = cli("iri", str(profile))
    assert text.returncode == 0 and "overall IRI" in text.stdout and "iri_m_per_km" in text.stdout


def test_iri_offset_chainage(cli, tmp_path):
    p = tmp_path / "off.txt"
    x = 1000.0 + np.arange(4001) * 0.05
    np.savetxt(p, np.c_[x, 0.002 * np.sin(2 * np.pi * x / 5.0)], header="distance elevation", comments="")
    out = _json(cli("iri", str(p), "--start", "1050", "--format", "json"))
    assert out["intervals"][0]["start_m"] == pytest.approx(1050.0)
    assert out["intervals"][-1]["end_m"] == pytest.approx(1200.0)


# Reference values the two commands are checked against (SCIENCE.md §5, docs/calibration.md).
# Table 8 of the paper (field-measured profiles, 100 m): b1 in m/s² per m/km.
TABLE8_B1 = {20: 0.08, 40: 0.14, 60: 0.19}
# The model table of docs/calibration.md (quarter-bus over ISO 8608 w = 2 profiles, classes A-C;
# class range B-C moves it < 0.2 %, --params table5 < 0.9 %): what `ride` and `calibrate` must give
# on the w = 2 profiles `profile generate` writes.
MODEL_W2_B1 = {20: 0.071, 40: 0.102, 60: 0.124}
# The model's relative scatter of one 100 m interval about BRI = b1·IRI (sigma_rel of
# `busride calibrate --profiles 100 --length 300 --class-range A-C --seed 0`, 800 intervals per
# speed; it is sqrt(1/R² − 1) of the table's R² 0.977–0.997). b1 fitted on n intervals has a
# standard error of about sigma_rel / sqrt(n); the tests allow 3 of them.
MODEL_W2_SIGMA_REL = {20: 0.063, 40: 0.105, 60: 0.134}


def _b1_tolerance(speed: int, n: int) -> float:
    """Relative tolerance of a b1 fitted on n intervals: 3 standard errors + the table's rounding."""
    return 3 * MODEL_W2_SIGMA_REL[speed] / np.sqrt(n) + 0.0005 / MODEL_W2_B1[speed]


def test_ride_json_contract(profile, cli):
    out = _json(cli("ride", str(profile), "--speed-kmh", "40", "--format", "json"))
    assert [(iv["start_m"], iv["end_m"]) for iv in out["intervals"]] == [(0, 100), (100, 200), (200, 250)]
    for iv in out["intervals"]:
        assert set(iv) == {"start_m", "end_m", "bri_m_s2", "iri_m_per_km"}
    iri = _json(cli("iri", str(profile), "--format", "json"))
    assert [iv["iri_m_per_km"] for iv in out["intervals"]] == pytest.approx([iv["iri_m_per_km"] for iv in iri["intervals"]])

    def b1(res) -> float:
        # through-origin fit Σ IRI·BRI / Σ IRI² over the two intervals without the pothole (0–100,
        # 200–250 m): the pothole is a localised non-power-law feature the w = 2 model table
        # does not describe (it raises that interval's IRI by half and its BRI less)
        ivs = [res["intervals"][k] for k in (0, 2)]
        return (sum(iv["iri_m_per_km"] * iv["bri_m_s2"] for iv in ivs)
                / sum(iv["iri_m_per_km"] ** 2 for iv in ivs))

    # BRI / IRI of this class-B w = 2 road is the model table's b1 within 3 standard errors of a
    # 2-interval fit (±23 % at 40 km/h; measured +0.5 %) — and not the paper's field b1 (0.14 is
    # +37 %: the model reads w = 2 roads lower than Table 8, docs/calibration.md)
    assert b1(out) == pytest.approx(MODEL_W2_B1[40], rel=_b1_tolerance(40, 2))
    assert b1(out) < TABLE8_B1[40] / (1 + _b1_tolerance(40, 2))
    # the pothole interval vibrates the seat more than the plain ones
    assert out["intervals"][1]["bri_m_s2"] > max(out["intervals"][k]["bri_m_s2"] for k in (0, 2))
    # the overall BRI is the length-weighted RMS of the intervals
    lengths = np.array([iv["end_m"] - iv["start_m"] for iv in out["intervals"]])
    bri = np.array([iv["bri_m_s2"] for iv in out["intervals"]])
    assert out["overall_bri_m_s2"] == pytest.approx(float(np.sqrt(np.sum(bri**2 * lengths) / lengths.sum())))
    # 60 km/h with the absolute Table 5 parameters: the model b1(60) (table5 within 0.9 %; ±30 %,
    # measured +5 %), and more vibration than at 40 km/h on every plain interval
    faster = _json(cli("ride", str(profile), "--speed-kmh", "60", "--format", "json", "--params", "table5"))
    assert faster["params"] == "table5" and faster["speed_kmh"] == 60
    assert b1(faster) == pytest.approx(MODEL_W2_B1[60], rel=_b1_tolerance(60, 2) + 0.009)
    for k in (0, 2):
        assert faster["intervals"][k]["bri_m_s2"] > out["intervals"][k]["bri_m_s2"]


def test_ride_estimator_reconstruction_reads_the_true_iri(profile, cli):
    out = _json(cli("ride", str(profile), "--speed-kmh", "40", "--estimator", "reconstruction", "--format", "json"))
    assert out["estimator"] == "reconstruction" and out["noise_m_s2"] == 0.02 and out["seed"] == 0
    for iv in out["intervals"]:
        assert set(iv) == {"start_m", "end_m", "bri_m_s2", "iri_m_per_km", "iri_estimated_m_per_km", "iri_sigma_m_per_km"}
        # against the golden car on the true profile (measured within 0.8 %, pothole interval included)
        assert iv["iri_estimated_m_per_km"] == pytest.approx(iv["iri_m_per_km"], rel=0.03)
        assert 0 < iv["iri_sigma_m_per_km"] < 0.1 * iv["iri_m_per_km"]
    plain = _json(cli("ride", str(profile), "--speed-kmh", "40", "--format", "json"))
    assert [iv["iri_m_per_km"] for iv in plain["intervals"]] == [iv["iri_m_per_km"] for iv in out["intervals"]]
    again = _json(cli("ride", str(profile), "--speed-kmh", "40", "--estimator", "reconstruction", "--format", "json"))
    other = _json(cli("ride", str(profile), "--speed-kmh", "40", "--estimator", "reconstruction", "--seed", "1",
                      "--format", "json"))
    est = [iv["iri_estimated_m_per_km"] for iv in out["intervals"]]
    assert [iv["iri_estimated_m_per_km"] for iv in again["intervals"]] == est          # the seed fixes the noise
    assert [iv["iri_estimated_m_per_km"] for iv in other["intervals"]] != est


def test_ride_estimator_ratio_is_bri_over_b1_at_a_bin_centre(profile, cli):
    out = _json(cli("ride", str(profile), "--speed-kmh", "40", "--estimator", "ratio", "--calibration", "paper",
                    "--noise-m-s2", "0", "--format", "json"))
    assert out["calibration"] == "paper"
    for iv in out["intervals"][1:]:      # the first interval's BRI differs by the start-up transient only
        assert iv["iri_estimated_m_per_km"] == pytest.approx(iv["bri_m_s2"] / TABLE8_B1[40], rel=0.01)
    csv_out = cli("ride", str(profile), "--speed-kmh", "40", "--estimator", "ratio", "--format", "csv")
    assert csv_out.returncode == 0, csv_out.stderr
    assert list(csv.DictReader(csv_out.stdout.splitlines()))[0]["iri_estimated_m_per_km"]


def test_ride_estimator_on_a_flat_road_reports_null_not_a_guess(cli, tmp_path):
    p = tmp_path / "flat.txt"
    x = np.arange(4001) * 0.05
    np.savetxt(p, np.c_[x, 0 * x], header="distance elevation", comments="")
    out = _json(cli("ride", str(p), "--speed-kmh", "40", "--estimator", "reconstruction", "--format", "json"))
    # the seat signal is pure sensor noise: no usable band, so no estimate
    assert [iv["iri_estimated_m_per_km"] for iv in out["intervals"]] == [None, None]


def test_ride_estimator_options_are_checked(profile, cli):
    assert "--noise-m-s2 must be" in _error(cli, "ride", str(profile), "--speed-kmh", "40", "--estimator",
                                            "reconstruction", "--noise-m-s2", "-1")
    assert "--seed must be" in _error(cli, "ride", str(profile), "--speed-kmh", "40", "--estimator", "ratio",
                                      "--seed", "-3")
    assert "no such file" in _error(cli, "ride", str(profile), "--speed-kmh", "40", "--estimator", "ratio",
                                    "--calibration", "/nonexistent/table.json")


def test_calibrate_model_contract_and_table_file(cli, tmp_path):
    out_file = tmp_path / "cal.json"
    proc = cli("calibrate", "--profiles", "6", "--length", "200", "--class-range", "A-B", "--speeds", "20,40,60",
               "--seed", "2", "--out", str(out_file), "--format", "json")
    out = _json(proc)
    assert out["speeds_kmh"] == [20, 40, 60]
    assert out["n_points"] == [12, 12, 12]                     # 6 profiles × 2 whole 100 m intervals
    # b1 is the model table's within 3 standard errors of a 12-interval fit (±6.2 %, ±9.6 %, ±12 %;
    # seeds 0–6 stay within 5.5 %); it is the w = 2 model, not Table 8 (0.08, 0.14, 0.19)
    for v, b in zip((20, 40, 60), out["b1"]):
        assert b == pytest.approx(MODEL_W2_B1[v], rel=_b1_tolerance(v, 12)), v
    # b1 ∝ v^((w−1)/2) for G_d ∝ n^−w (docs/calibration.md): b1(60)/b1(20) = √3 = 1.73 for w = 2
    # (seeds 0–6: 1.65–1.78, hence ±6 %); Table 8's field roads grow faster (0.19/0.08 = 2.4)
    assert out["b1"][2] / out["b1"][0] == pytest.approx(np.sqrt(3), rel=0.06)
    # one-w synthetic roads differ only in level and phases: R² near the model table's 0.977–0.997,
    # far above Table 8's 0.73–0.82 (12 intervals scatter more: seeds 0–6 gave 0.951–0.9995)
    assert all(0.9 < r <= 1 for r in out["r2"])
    assert len(out["sigma_rel"]) == 3 and all(0 < s < 0.2 for s in out["sigma_rel"])
    from busride.pipeline.science.calibration import CalibrationTable
    table = CalibrationTable.load(out_file)
    assert list(table.b1) == pytest.approx(out["b1"])
    again = _json(cli("calibrate", "--profiles", "6", "--length", "200", "--class-range", "A-B", "--speeds", "20,40,60",
                      "--seed", "2", "--format", "json"))
    assert again["b1"] == out["b1"]                                                     # seeded


def test_calibrate_model_for_the_bus_types_seat_and_roads(cli, tmp_path):
    """--seat-ahead-m / --wheelbase-m: the seat between the axles rides (1 − a)·rear + a·front, a = d/L;
    where the comb (1 − a + a·e^{jφ}) is dense (low speed) the mean power factor is 1 − 2a(1 − a):
    a = 1/5.9 → √0.719 = 0.848 on b1 (measured 0.85–0.87 at 10–20 km/h; ±5 %)."""
    common = ("calibrate", "--profiles", "6", "--length", "200", "--class-range", "A-B", "--speeds", "10,20",
              "--seed", "2", "--format", "json")
    base = _json(cli(*common))
    geo = _json(cli(*common, "--seat-ahead-m", "1", "--wheelbase-m", "5.9"))
    a = 1 / 5.9
    for b, g in zip(base["b1"], geo["b1"]):
        assert g / b == pytest.approx(np.sqrt(1 - 2 * a * (1 - a)), rel=0.05)
    assert "seat 1 m ahead of the rear axle on a 5.9 m wheelbase" in geo["source"]
    wav = _json(cli(*common, "--waviness-range", "1.8-3.0"))
    assert "w uniform 1.8–3" in wav["source"] and wav["b1"] != base["b1"]
    assert "--seat-ahead-m / --wheelbase-m" in _error(cli, *common, "--seat-ahead-m", "3", "--wheelbase-m", "5.9")
    assert "--seat-ahead-m / --wheelbase-m" in _error(cli, *common, "--seat-ahead-m", "1")
    assert "--waviness-range must be LO-HI" in _error(cli, *common, "--waviness-range", "3-1.8")
    assert "--waviness-range must be LO-HI" in _error(cli, *common, "--waviness-range", "2")
    survey, passes = _field_files(tmp_path)
    assert "field calibration measures" in _error(cli, "calibrate", "--survey", str(survey), "--passes", str(passes),
                                                  "--seat-ahead-m", "1", "--wheelbase-m", "5.9")


def _field_files(tmp_path, b1=(0.08, 0.14), flagged_bad=True):
    rng = np.random.default_rng(0)
    segs = [f"S{i:03d}" for i in range(40)]
    iri = dict(zip(segs, rng.uniform(2.0, 7.0, len(segs))))
    survey = tmp_path / "survey.csv"
    with open(survey, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["segment_id", "iri_m_per_km"])
        w.writerows([s, f"{v:.4f}"] for s, v in iri.items())
    passes = tmp_path / "passes.csv"
    with open(passes, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["segment_id", "bus_type", "speed_kmh", "bri_m_s2", "flags", "bus_id"])
        for s in segs:
            for speed, b in zip((20.0, 40.0), b1):
                for bus_type, scale in (("12m", 1.0), ("artic", 0.8)):
                    v = speed + rng.uniform(-4, 4)
                    w.writerow([s, bus_type, f"{v:.2f}", f"{scale * b * iri[s] * (1 + 0.05 * rng.normal()):.5f}", "", "b1"])
            if flagged_bad:  # flagged passes with absurd BRI must be ignored
                w.writerow([s, "12m", "40", "9.99", "gps_poor", "b2"])
        w.writerow(["UNSURVEYED", "12m", "40", "5.0", "", "b3"])
    return survey, passes


def test_calibrate_field_per_bus_type(cli, tmp_path):
    survey, passes = _field_files(tmp_path)
    out = _json(cli("calibrate", "--survey", str(survey), "--passes", str(passes), "--bus-type", "12m",
                    "--speeds", "20,40", "--format", "json", "--out", str(tmp_path / "f.json")))
    # the nodes sit at the segments' mean speed of each bin (passes drawn at 20 ± 4 and 40 ± 4 km/h)
    assert out["bins_kmh"] == [20, 40] and out["speeds_kmh"] == pytest.approx([20, 40], abs=1.0) and out["bus_type"] == "12m"
    assert out["b1"] == pytest.approx([0.08, 0.14], rel=0.03)
    assert out["n_points"] == [40, 40] and out["n_segments"] == [40, 40]
    assert all(0 < s < 0.03 for s in out["b1_se_rel"])      # 5 % noise over 40 segments: ≈ 0.8 %
    both = _json(cli("calibrate", "--survey", str(survey), "--passes", str(passes), "--speeds", "20,40",
                     "--format", "json", "--out", str(tmp_path / "t.json")))
    tables = {t["bus_type"]: t for t in both["tables"]}
    assert tables["artic"]["b1"] == pytest.approx([0.064, 0.112], rel=0.03)
    assert (tmp_path / "t.artic.json").exists() and (tmp_path / "t.12m.json").exists()


def test_help_explains_options(cli):
    for cmd in (["iri"], ["ride"], ["profile", "generate"], ["calibrate"]):
        proc = cli(*cmd, "--help")
        assert proc.returncode == 0
        for opt in ("--format",) if cmd != ["profile", "generate"] else ("--class", "--defect", "--waviness"):
            assert opt in proc.stdout


def _error(cli, *args):
    proc = cli(*args)
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


def test_errors_profile_files(cli, tmp_path):
    assert "no such file" in _error(cli, "iri", str(tmp_path / "missing.csv"))
    p = tmp_path / "nan.csv"
    p.write_text("d,e\n0,0\n0.025,nan\n0.05,0\n")
    assert "line 3: elevation is nan" in _error(cli, "iri", str(p))
    p = tmp_path / "cols.csv"
    p.write_text("0,0,0\n0.025,0,0\n0.05,0,0\n")
    assert "line 1: expected 2 columns" in _error(cli, "iri", str(p))
    p = tmp_path / "gap.csv"
    p.write_text("0 0\n0.025 0\n0.05 0\n0.1 0\n0.125 0\n")
    assert "line 4: spacing" in _error(cli, "ride", str(p), "--speed-kmh", "30")
    x = np.arange(2001) * 0.025                       # 50 m: shorter than one 100 m interval
    p = tmp_path / "short.csv"
    np.savetxt(p, np.c_[x, 0 * x], delimiter=",")
    assert "shorter than one 100 m interval" in _error(cli, "iri", str(p))
    assert "shorter than one" in _error(cli, "ride", str(p), "--speed-kmh", "30")


def test_errors_options(cli, profile, tmp_path):
    assert "--speed-kmh must be a positive" in _error(cli, "ride", str(profile), "--speed-kmh", "0")
    assert "--speed-kmh must be a positive" in _error(cli, "ride", str(profile), "--speed-kmh", "-10")
    assert "--start 900" in _error(cli, "iri", str(profile), "--start", "900")
    assert "--interval must be a positive" in _error(cli, "iri", str(profile), "--interval", "0")
    assert "--class-range" in _error(cli, "calibrate", "--class-range", "C-A")
    assert "--class-range" in _error(cli, "calibrate", "--class-range", "X-Z")
    assert "--speeds" in _error(cli, "calibrate", "--speeds", "10,0,30")
    assert "shorter than one" in _error(cli, "calibrate", "--length", "50")
    assert "unknown ISO 8608 class" in _error(cli, "profile", "generate", "--class", "Q", "--out", str(tmp_path / "q.csv"))
    assert "KIND@METRES" in _error(cli, "profile", "generate", "--defect", "pothole", "--out", str(tmp_path / "q.csv"))
    assert "no parameter 'width'" in _error(cli, "profile", "generate", "--length", "100", "--defect", "bump@50:width=2",
                                            "--out", str(tmp_path / "q.csv"))
    assert "outside the profile" in _error(cli, "profile", "generate", "--length", "100", "--defect", "bump@500",
                                           "--out", str(tmp_path / "q.csv"))
    assert "cannot write" in _error(cli, "profile", "generate", "--length", "10", "--out", str(tmp_path / "no" / "x.csv"))


def test_errors_field_calibration(cli, tmp_path):
    survey, passes = _field_files(tmp_path)
    assert "both --survey and --passes" in _error(cli, "calibrate", "--survey", str(survey))
    assert "no such file" in _error(cli, "calibrate", "--survey", str(tmp_path / "x.csv"), "--passes", str(passes))
    bad = tmp_path / "bad_cols.csv"
    bad.write_text("segment,iri\nS000,3\n")
    assert "missing column 'segment_id'" in _error(cli, "calibrate", "--survey", str(bad), "--passes", str(passes))
    nan = tmp_path / "nan_survey.csv"
    nan.write_text("segment_id,iri_m_per_km\nS000,3\nS001,nan\n")
    assert "line 3: iri_m_per_km" in _error(cli, "calibrate", "--survey", str(nan), "--passes", str(passes))
    neg = tmp_path / "neg_passes.csv"
    neg.write_text("segment_id,bus_type,speed_kmh,bri_m_s2,flags\nS000,12m,-5,0.3,\n")
    assert "line 2: speed_kmh must be > 0" in _error(cli, "calibrate", "--survey", str(survey), "--passes", str(neg))
    assert "no unflagged pass of bus type 'tram'" in _error(cli, "calibrate", "--survey", str(survey), "--passes",
                                                            str(passes), "--bus-type", "tram")


# --- issue 12: physical limits, decode errors, no unusable table written ----------------------------

def _exact_error(cli, command: str, *args) -> str:
    """The one line after "busride COMMAND: error: " (exit 2, no traceback, nothing on stdout)."""
    proc = cli(*args)
    assert proc.returncode == 2 and proc.stdout == "" and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"busride {command}: error: "), proc.stderr
    return lines[0].removeprefix(f"busride {command}: error: ")


def _profile_with(tmp_path, name: str, row: int, value: str) -> tuple:
    x = np.arange(12001) * 0.025  # 300 m
    lines = ["distance_m,elevation_m"] + [f"{d:.3f},{0.002 * np.sin(d):.6f}" for d in x]
    lines[row] = f"{x[row - 1]:.3f},{value}"
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p, row + 1  # file line


@pytest.mark.parametrize("value", ["1e308", "-1e308", "12000"])
def test_iri_and_ride_refuse_an_elevation_beyond_the_physical_limit(cli, tmp_path, value):
    # Issue 12: 1e308 gave silent null IRIs in `iri` and an empty result in `ride`.
    p, line = _profile_with(tmp_path, "p.csv", 4001, value)
    want = (f"{p} line {line}: elevation {float(value):g} m is beyond the physical limit |elevation| <= 10000 m "
            "(elevations are metres; millimetres would be a unit error)")
    assert _exact_error(cli, "iri", "iri", str(p)) == want
    assert _exact_error(cli, "ride", "ride", str(p), "--speed-kmh", "30") == want


def test_iri_refuses_metres_of_excursion_in_100_m(cli, tmp_path):
    p, line = _profile_with(tmp_path, "spike.csv", 6001, "11")  # at 150 m: 11 m above a flat road
    assert _exact_error(cli, "iri", "iri", str(p)) == (
        f"{p} line {line}: elevation 11 m: the profile from 100 to 199.975 m spans 11 m about its grade line; "
        "a road stays within 10 m per 100 m (elevations are metres; millimetres would be a unit error)")
    mm = tmp_path / "mm.csv"  # a class-B profile in millimetres: written as metres it is no road
    assert cli("profile", "generate", "--class", "B", "--length", "300", "--out", str(mm)).returncode == 0
    assert cli("iri", str(mm)).returncode == 0
    rows = mm.read_text().splitlines()
    head = [r for r in rows if r.startswith("#") or r.startswith("distance")]
    body = [f"{d},{float(e) * 1000:.6f}" for d, e in (r.split(",") for r in rows[len(head):])]
    mm.write_text("\n".join(head + body) + "\n")
    assert "a road stays within 10 m per 100 m" in _exact_error(cli, "iri", "iri", str(mm))


def test_profile_files_that_are_not_text_or_too_long(cli, tmp_path):
    p = tmp_path / "bin.csv"
    p.write_bytes(b"distance_m,elevation_m\n0,0\n\xfe\n")
    assert _exact_error(cli, "iri", "iri", str(p)) == f"{p} is not UTF-8 text (byte 0xfe at offset 27)"
    d = tmp_path / "far.csv"
    d.write_text("0,0\n1e300,0\n2e300,0\n")
    assert _exact_error(cli, "iri", "iri", str(d)) == (
        f"{d} line 2: distance 1e300 m is beyond the physical limit |distance| <= 4e+07 m (the Earth's circumference)")


def test_generate_never_writes_a_profile_iri_would_refuse(cli, tmp_path):
    out = tmp_path / "deep.csv"
    msg = _exact_error(cli, "profile", "profile", "generate", "--length", "200", "--defect", "pothole@50:depth=30", "--out", str(out))
    assert msg.startswith(f"--out {out}: not written, the generated profile is no road: elevation -30") and not out.exists()
    # the standard's roughest class still is a profile (ISO 8608 class H at the default waviness)
    assert cli("profile", "generate", "--class", "H", "--length", "300", "--out", str(out)).returncode == 0
    assert cli("iri", str(out)).returncode == 0


def test_ride_option_magnitudes(cli, profile):
    assert _exact_error(cli, "ride", "ride", str(profile), "--speed-kmh", "1e308") == (
        "--speed-kmh 1e+308 is beyond the physical limit of 162 km/h (a city bus; ingest refuses faster fixes)")
    assert _exact_error(cli, "ride", "ride", str(profile), "--speed-kmh", "30", "--fs", "1e308") == (
        "--fs must be at least 100 Hz (W_k) and at most 10000 Hz, got 1e+308")
    assert _exact_error(cli, "ride", "ride", str(profile), "--speed-kmh", "30", "--run-in", "1e308") == (
        "--run-in must be 0..60 s (the start-up transient settles in seconds), got 1e+308")


def test_calibrate_on_a_binary_file_is_a_decode_error(cli, tmp_path):
    # Issue 12: UnicodeDecodeError traceback.
    garbage = tmp_path / "garbage.bin"
    garbage.write_bytes(bytes(range(256)) * 4)
    survey, passes = _field_files(tmp_path)
    assert _exact_error(cli, "calibrate", "calibrate", "--survey", str(garbage), "--passes", str(passes)) == (
        f"{garbage} is not UTF-8 text (byte 0x80 at offset 128)")
    assert _exact_error(cli, "calibrate", "calibrate", "--survey", str(survey), "--passes", str(garbage)) == (
        f"{garbage} is not UTF-8 text (byte 0x80 at offset 128)")


@pytest.mark.parametrize("which, row, message", [
    ("survey", "S000,1e308", "line 2: iri_m_per_km 1e308 m/km is beyond the physical limit of 50 m/km "
                             "(rougher than any road a bus drives; IRI in in/mi?)"),
    ("passes", "S000,12m,30,1e300,,b1", "line 2: bri_m_s2 1e300 m/s² is beyond the physical limit of 200 m/s² "
                                       "(an RMS cannot exceed the largest acceleration ingest accepts)"),
    ("passes", "S000,12m,500,0.3,,b1", "line 2: speed_kmh 500 km/h is beyond the physical limit of 162 km/h "
                                      "(no city bus; ingest refuses faster fixes)"),
])
def test_calibrate_refuses_inputs_beyond_the_physical_limits(cli, tmp_path, which, row, message):
    survey, passes = _field_files(tmp_path)
    f = survey if which == "survey" else passes
    lines = f.read_text().splitlines()
    lines[1] = row
    f.write_text("\n".join(lines) + "\n")
    out = tmp_path / "cal.json"
    assert _exact_error(cli, "calibrate", "calibrate", "--survey", str(survey), "--passes", str(passes), "--out", str(out)) == (
        f"{f} {message}")
    assert not out.exists()


def test_calibrate_never_writes_a_non_finite_table(cli, tmp_path):
    # Issue 12: an overflowing fit wrote "b1": [Infinity], which survey then used as IRI 0.0 everywhere.
    # In the log-ratio fit that takes a ratio beyond e^709: surveyed IRIs ≈ 1e-310 with BRI 1.
    survey, passes = tmp_path / "s.csv", tmp_path / "p.csv"
    survey.write_text("segment_id,iri_m_per_km\n" + "".join(f"s{i},{i}e-310\n" for i in range(1, 6))
                      + "".join(f"t{i},3\n" for i in range(5)))
    rows_30 = "".join(f"s{i},std,30,1,\n" for i in range(1, 6))
    rows_50 = "".join(f"t{i},std,50,0.5,\n" * 3 for i in range(5))
    passes.write_text("segment_id,bus_type,speed_kmh,bri_m_s2,flags\n" + rows_30 + rows_50)
    out = tmp_path / "cal.json"
    proc = cli("calibrate", "--survey", str(survey), "--passes", str(passes), "--speeds", "30,50", "--out", str(out))
    assert "Warning" not in proc.stderr  # numpy's overflow warnings are not the message
    assert proc.returncode == 2 and proc.stderr == (
        "busride calibrate: error: bus type 'std': b1 at 30 km/h is inf; every b1 must be finite and > 0; "
        "no table written (look at that bin's passes and surveyed IRIs)\n")
    assert not out.exists()
    passes.write_text("segment_id,bus_type,speed_kmh,bri_m_s2,flags\n" + rows_50)
    assert cli("calibrate", "--survey", str(survey), "--passes", str(passes), "--speeds", "30,50", "--out", str(out)).returncode == 0
    table = json.loads(out.read_text())
    assert table["speeds_kmh"] == pytest.approx([50]) and table["b1"] == pytest.approx([0.5 / 3])
    assert table["b1_se_rel"] == [0.0] and table["n_segments"] == [5]


# --- issue 15: field calibration with segments as the unit, its uncertainty and its report ----------

def _survey_files(tmp_path, *, segments=30, bus_type="12m", sparse_bin=60.0, seed=4):
    """A simulated survey: b1(v) = 0.04·(v/10)^0.87, a per-segment shared ratio error of 8 % per bin and
    5 % noise per pass; 20 and 40 km/h from every segment, 60 km/h from only 3 of them."""
    rng = np.random.default_rng(seed)
    segs = [f"S{i:03d}" for i in range(segments)]
    iri = dict(zip(segs, rng.uniform(2.0, 7.0, len(segs))))
    survey = tmp_path / "survey.csv"
    survey.write_text("segment_id,iri_m_per_km\n" + "".join(f"{s},{v:.4f}\n" for s, v in iri.items()))
    passes = tmp_path / "passes.csv"
    with open(passes, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["segment_id", "bus_type", "speed_kmh", "bri_m_s2", "flags"])
        for k, s in enumerate(segs):
            for c in (20.0, 40.0) + ((sparse_bin,) if k < 3 else ()):
                eta = rng.normal(0, 0.08)
                for _ in range(int(rng.integers(2, 7))):
                    v = c + rng.uniform(-4, 4)
                    b1 = 0.04 * (v / 10) ** 0.87
                    w.writerow([s, bus_type, f"{v:.2f}", f"{b1 * iri[s] * np.exp(eta + rng.normal(0, 0.05)):.6f}", ""])
    return survey, passes


def test_calibrate_field_fit_its_uncertainty_and_report(cli, tmp_path):
    survey, passes = _survey_files(tmp_path, bus_type='<b>"x"&y')
    out, report = tmp_path / "cal.json", tmp_path / "report.html"
    proc = cli("calibrate", "--survey", str(survey), "--passes", str(passes), "--speeds", "20,30,40,50,60",
               "--format", "json", "--out", str(out), "--report", str(report), "--bootstrap", "500")
    assert proc.returncode == 0, proc.stderr
    # the sparse bin is refused and named, on stderr and in the table's notes
    assert ("calibrate: bus type '<b>\"x\"&y': bin 60 km/h (55–65 km/h): 3 segments (" in proc.stderr
            and "need ≥ 5 surveyed segments: bin left out of the table" in proc.stderr)
    res = json.loads(proc.stdout)
    assert res["bins_kmh"] == [20, 40] and res["refused_bins_kmh"] == [60] and res["n_segments"] == [30, 30]
    truth = [0.04 * (v / 10) ** 0.87 for v in res["speeds_kmh"]]
    for lo, t, hi in zip(res["b1_ci_low"], truth, res["b1_ci_high"]):
        assert lo < t < hi
    for se, se_b in zip(res["b1_se_rel"], res["b1_se_rel_bootstrap"]):
        assert 0.005 < se < 0.05 and abs(se_b / se - 1) < 0.25
    table = json.loads(out.read_text())
    assert table["b1_se_rel"] == res["b1_se_rel"] and table["n_segments"] == [30, 30]
    # the table is one the pipeline loads
    from busride.pipeline.science.calibration import load_calibration
    assert load_calibration(out).b1_se_known
    html = report.read_text()
    assert "<svg" in html and "&lt;b&gt;&quot;x&quot;&amp;y" in html and '<b>"x"' not in html
    assert "refused: bin 60 km/h" in html
    # seeded: the same bootstrap again
    again = json.loads(cli("calibrate", "--survey", str(survey), "--passes", str(passes), "--speeds", "20,30,40,50,60",
                           "--format", "json", "--bootstrap", "500").stdout)
    assert again["b1_se_rel_bootstrap"] == res["b1_se_rel_bootstrap"]


def test_calibrate_report_markdown_and_errors(cli, tmp_path):
    survey, passes = _survey_files(tmp_path)
    md = tmp_path / "cal report.md"
    proc = cli("calibrate", "--survey", str(survey), "--passes", str(passes), "--speeds", "20,30,40",
               "--report", str(md), "--bootstrap", "0", "--format", "csv")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == "bus_type,bin_kmh,speed_kmh,b1,ci_low,ci_high,b1_se_rel,n_segments,n_points,r2"
    svg = tmp_path / "cal report.svg"
    import xml.etree.ElementTree as ET
    assert ET.fromstring(svg.read_text()).tag.endswith("svg")
    assert "](cal%20report.svg)" in md.read_text() and "| 20 | ok |" in md.read_text()
    assert _exact_error(cli, "calibrate", "calibrate", "--survey", str(survey), "--passes", str(passes),
                        "--report", str(tmp_path / "r.pdf"), "--out", str(tmp_path / "never.json")) == (
        f"--report {tmp_path / 'r.pdf'}: give a .html file (plots inline) or a .md file (plots as .svg beside it)")
    assert not (tmp_path / "never.json").exists()
    assert _exact_error(cli, "calibrate", "calibrate", "--survey", str(survey), "--passes", str(passes),
                        "--min-segments", "40", "--speeds", "20,30,40") == (
        "bus type '12m': no speed bin has ≥ 40 surveyed segments and ≥ 3 passes (bin 20 km/h (15–25 km/h): 30 segments "
        f"({_passes_in(passes, 15, 25)} passes); need ≥ 40 surveyed segments; bin 40 km/h (35–45 km/h): 30 segments "
        f"({_passes_in(passes, 35, 45)} passes); need ≥ 40 surveyed segments); survey more segments at those speeds or "
        "lower --min-segments")
    assert "--min-segments must be ≥ 2" in _error(cli, "calibrate", "--survey", str(survey), "--passes", str(passes),
                                                  "--min-segments", "1")
    assert "--report is for a field calibration" in _error(cli, "calibrate", "--report", str(tmp_path / "x.html"))
    zero = tmp_path / "zero.csv"
    zero.write_text("segment_id,iri_m_per_km\nS000,0\n")
    assert "line 2: iri_m_per_km must be > 0" in _error(cli, "calibrate", "--survey", str(zero), "--passes", str(passes))


def _passes_in(passes, lo, hi) -> int:
    rows = list(csv.DictReader(open(passes)))
    return sum(lo <= float(r["speed_kmh"]) < hi for r in rows)
