"""`busride replay --pipeline` of a realistic demo's archive: with the settings the demo's pipeline
used (its summary.json ``pipeline``: estimator, sensor noise, the seat's position on the bus) the
replayed passes equal the live ones; without them the reconstruction reads otherwise — the options
are needed, not decoration. And the pipeline gives the same passes whatever the batching of its input
(one by one in event order, in batches as a replay, or minutes of traffic at once as live after a stall)."""

from __future__ import annotations

import json
from dataclasses import asdict
import sqlite3
import time
from pathlib import Path

from tests.conftest import run_cli

_START = time.strftime("%Y-%m-%dT%H:00:00Z", time.gmtime(time.time() - 3600))
_PASSES = "SELECT bus_id, segment_id, t_enter_ns, t_exit_ns, bri_m_s2, iri_reconstruction_m_per_km FROM passes ORDER BY 1, 2, 3"


def _replay(demo: Path, store: Path, *extra: str) -> None:
    run_cli("replay", str(demo / "archive"), "--pipeline", "--network", str(demo / "network.net"), "--store", str(store),
            "--calibration", str(demo / "calibration.json"), *extra, check=True, timeout=600)


def test_replay_of_a_realistic_demo_takes_its_pipeline_settings(tmp_path: Path):
    demo = tmp_path / "demo"
    run_cli("demo", "--out", str(demo), "--scenario", "realistic", "--buses", "4", "--duration", "300", "--seed", "2",
            "--no-progress", "--calibration-profiles", "20", "--start", _START, "--survey-segments", "2", check=True,
            timeout=900)
    settings = json.loads((demo / "summary.json").read_text())["pipeline"]
    assert settings["seat_ahead_m"] > 0 and settings["wheelbase_m"] > settings["seat_ahead_m"]

    same, plain = tmp_path / "same.sqlite", tmp_path / "plain.sqlite"
    _replay(demo, same, "--estimator", settings["estimator"], "--sensor-noise-m-s2", repr(settings["noise_m_s2"]),
            "--seat-ahead-m", repr(settings["seat_ahead_m"]), "--wheelbase-m", repr(settings["wheelbase_m"]),
            "--survey", str(demo / "survey.csv"))
    _replay(demo, plain)
    # the per-bus table too: the replay's fleet calibration anchored to the demo's survey, as the demo's was
    assert (demo / "survey.csv").read_text().count("\n") > 1
    buses = "SELECT bus_id, gain, gain_ci_low, gain_ci_high FROM buses ORDER BY bus_id"
    assert sqlite3.connect(same).execute(buses).fetchall() == sqlite3.connect(demo / "segments.sqlite").execute(buses).fetchall()
    live = sqlite3.connect(demo / "segments.sqlite").execute(_PASSES).fetchall()
    again = sqlite3.connect(same).execute(_PASSES).fetchall()
    other = sqlite3.connect(plain).execute(_PASSES).fetchall()
    assert live and again == live and [r[:5] for r in other] == [r[:5] for r in live]
    recon = [(a[5], c[5]) for a, c in zip(live, other) if a[5] is not None and c[5] is not None]
    usable = sqlite3.connect(demo / "segments.sqlite").execute("SELECT COUNT(*) FROM passes WHERE flags = ''").fetchone()[0]
    assert len(recon) > 0.8 * usable   # the reconstruction runs on usable passes only (docs/estimators.md)
    # the seat read as if over the rear axle: the reconstruction ≈ 16 % low (docs/estimators.md)
    plain_rel = sorted(c / a - 1 for a, c in recon)
    assert plain_rel[len(plain_rel) // 2] < -0.05

    # the same archive through the stage in event order one by one, and in batches of ≈ 1.5, 4 and 10 min of the
    # fleet's traffic: a pass whose trailing GPS fix comes in the same batch as minutes of acceleration
    # was once built without it (docs/estimators.md §Replay)
    by_batch = [_stage_passes(demo, settings, n) for n in (1, 700, 2000, 5000)]
    assert by_batch[0] and all(b == by_batch[0] for b in by_batch[1:])


def _stage_passes(demo: Path, settings: dict, batch: int) -> list:
    from busride.ingest.replay import iter_replay
    from busride.pipeline.network import open_network
    from busride.pipeline.passes.stage import PipelineStage
    from busride.pipeline.science.calibration import load_calibration

    records = [d.record for d in iter_replay(sorted(str(p) for p in (demo / "archive").glob("*.mcap")))]
    out: list = []
    stage = PipelineStage(open_network(demo / "network.net"), {"default": load_calibration(demo / "calibration.json")}, None,
                          on_passes=out.extend, **settings)
    for i in range(0, len(records), batch):
        chunk = records[i:i + batch]
        stage.on_messages(chunk) if batch > 1 else stage.on_message(chunk[0])
    stage.flush()
    return sorted(json.dumps(asdict(p), sort_keys=True) for p in out)   # every field, NaN as NaN


def test_replay_refuses_a_seat_it_cannot_invert(tmp_path: Path):
    archive = tmp_path / "archive"
    archive.mkdir()
    proc = run_cli("replay", str(archive), "--pipeline", "--network", "x.net", "--store", str(tmp_path / "s.sqlite"),
                   "--seat-ahead-m", "3", "--wheelbase-m", "5.9")
    assert proc.returncode == 2
