"""`busride demo|fleet --scenario/--sensor-gain-spread/--drift` as a user runs them (real processes)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest


def test_demo_realistic_writes_the_drifting_bus_to_the_truth(cli, tmp_path: Path):
    out = tmp_path / "demo"
    r = cli("demo", "--out", str(out), "--scenario", "realistic", "--buses", "3", "--duration", "60", "--seed", "2",
            "--calibration-profiles", "4", "--no-progress", "--start", "2026-12-01T08:00:00Z", check=True, timeout=600)
    assert "scenario realistic: seat model half-bus" in r.stdout
    with open(out / "truth" / "buses.csv", newline="") as f:
        buses = list(csv.DictReader(f))
    assert len(buses) == 3
    drifting = [b for b in buses if b["drift_at_s"]]
    assert len(drifting) == 1                              # the scenario's one drifting bus, +30 % halfway
    assert float(drifting[0]["drift_at_s"]) == 30.0 and float(drifting[0]["drift_factor"]) == pytest.approx(1.3)
    assert all(0.9 <= float(b["gain"]) <= 1.1 for b in buses) and len({b["gain"] for b in buses}) == 3
    assert {b["seat_model"] for b in buses} == {"half-bus"}
    assert (out / "passes.csv").exists() and (out / "accuracy.json").exists()
    # the model table is the bus type's (the seat the reconstruction is told) on the city's roads
    import json
    source = json.loads((out / "calibration.json").read_text())["source"]
    assert "seat 1 m ahead of the rear axle on a 5.9 m wheelbase" in source and "w uniform 1.8–3" in source


def test_demo_default_truth_has_exact_gains(cli, tmp_path: Path):
    out = tmp_path / "demo"
    cli("demo", "--out", str(out), "--buses", "2", "--duration", "20", "--calibration-profiles", "4", "--no-progress",
        "--drift", "bus001@10:-20%", check=True, timeout=600)
    with open(out / "truth" / "buses.csv", newline="") as f:
        buses = list(csv.DictReader(f))
    assert [(b["gain"], b["drift_at_s"], b["drift_factor"], b["seat_model"]) for b in buses] == [
        ("1", "", "", "quarter-bus"), ("1", "10", "0.8", "quarter-bus")]


@pytest.mark.parametrize("args, says", [
    (["--drift", "bus001@10"], "--drift 'bus001@10': expected BUS@T:±P%"),
    (["--drift", "bus009@10:+30%"], "no bus 'bus009'"),
    (["--drift", "bus001@999:+30%"], "not inside the run"),
    (["--drift", "none", "--drift", "bus001@5:+5%"], "cannot be combined"),
    (["--sensor-gain-spread", "1.5"], "--sensor-gain-spread must be in [0, 1)"),
])
@pytest.mark.parametrize("command", ["demo", "fleet"])
def test_bad_options_are_one_clear_error(cli, tmp_path: Path, command: str, args: list[str], says: str):
    base = ["--buses", "2", "--duration", "60"] + (["--connect", "tcp/127.0.0.1:9"] if command == "fleet" else
                                                    ["--out", str(tmp_path / "o")])
    r = cli(command, *base, *args)
    assert r.returncode == 2, r.stderr
    assert says in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("args, says", [
    (["--fault", "bus001:clip"], "--fault 'bus001:clip': expected BUS:KIND@VALUE"),
    (["--fault", "bus001:melt@3"], "unknown fault 'melt'"),
    (["--fault", "bus009:clip@3"], "no bus 'bus009'"),
    (["--fault", "bus001:jitter@1", "--fault", "bus001:jitter@2"], "a second jitter fault for bus001"),
    (["--fault", "bus001:resonance@500"], "below 0.45 × the rate"),
])
@pytest.mark.parametrize("command", ["demo", "fleet"])
def test_bad_faults_are_one_clear_error(cli, tmp_path: Path, command: str, args: list[str], says: str):
    base = ["--buses", "2", "--duration", "60"] + (["--connect", "tcp/127.0.0.1:9"] if command == "fleet" else
                                                    ["--out", str(tmp_path / "o")])
    r = cli(command, *base, *args)
    assert r.returncode == 2, r.stderr
    assert says in r.stderr and "Traceback" not in r.stderr


def test_demo_faults_reach_the_per_bus_table_the_export_and_the_log(cli, tmp_path: Path):
    """Each injected fault flagged on its bus, no sample flag on the others: simulator → Zenoh → ingest →
    stage → store, then `busride export buses` (real processes). With a profiler survey (`--survey-segments`)."""
    import json

    out = tmp_path / "demo"
    r = cli("demo", "--out", str(out), "--scenario", "realistic", "--drift", "none", "--buses", "7", "--duration", "360",
            "--seed", "3", "--calibration-profiles", "4", "--no-progress", "--start", "2026-12-01T08:00:00Z",
            "--fault", "bus001:clip@1.5", "--fault", "bus002:resonance@12", "--fault", "bus003:jitter@0.2",
            "--fault", "bus004:dropout@5", "--survey-segments", "2", check=True, timeout=900)
    # the simulated profiler survey: the truth within its 2 % error, anchoring the gains, not compared
    with open(out / "truth" / "segments.csv", newline="") as f:
        true_iri = {s["segment_id"]: float(s["iri_m_per_km"]) for s in csv.DictReader(f)}
    with open(out / "survey.csv", newline="") as f:
        survey = {s["segment_id"]: float(s["iri_m_per_km"]) for s in csv.DictReader(f)}
    assert survey and all(abs(v / true_iri[sid] - 1) < 0.1 for sid, v in survey.items())
    assert "profiler survey:" in r.stdout
    acc = json.loads((out / "accuracy.json").read_text())
    assert not set(survey) & {row["segment_id"] for row in acc["segments"]}
    with open(out / "truth" / "buses.csv", newline="") as f:
        assert [b["faults"] for b in csv.DictReader(f)] == ["", "clip@1.5", "resonance@12", "jitter@0.2%", "dropout@5%", "", ""]
    rows = json.loads(cli("export", "buses", "--store", str(out / "segments.sqlite"), "--format", "json", check=True).stdout)
    rows = rows["buses"] if isinstance(rows, dict) else rows
    sample = {"clipping", "gps_fix_gaps", "gps_hdop", "gps_outliers", "mount_resonance", "rate_jitter", "sample_dropouts"}
    got = {b["bus_id"]: sorted(set(b["health"]) & sample) for b in rows}
    assert {b: f for b, f in got.items() if f} == {"bus001": ["clipping"], "bus002": ["mount_resonance"],
                                                   "bus003": ["rate_jitter"], "bus004": ["sample_dropouts"]}, (rows, r.stderr[-4000:])
    for bus, flag in (("bus001", "clipping"), ("bus002", "mount_resonance"), ("bus003", "rate_jitter"), ("bus004", "sample_dropouts")):
        assert f"bus {bus}: sensor health {flag}" in r.stderr, r.stderr[-4000:]
