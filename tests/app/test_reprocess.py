"""`busride replay --pipeline` of a realistic demo's archive: with the settings the demo's pipeline
used (its summary.json ``pipeline``: estimator, sensor noise, the seat's position on the bus) the
replay reproduces the live passes; without them the reconstruction reads otherwise — the options are
needed, not decoration.

Exactly equal are the passes themselves and their BRI; a few passes' reconstruction can differ
slightly between live and replay (seen: 1 pass in 154, by 0.1 %, in 2 of 4 runs on a loaded machine;
not reproduced by feeding the live run's own batches again — docs/estimators.md §Replay), so the
reconstruction is compared per pass within 1 % and exactly for nearly all."""

from __future__ import annotations

import json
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
            "--no-progress", "--calibration-profiles", "20", "--start", _START, check=True, timeout=900)
    settings = json.loads((demo / "summary.json").read_text())["pipeline"]
    assert settings["seat_ahead_m"] > 0 and settings["wheelbase_m"] > settings["seat_ahead_m"]

    same, plain = tmp_path / "same.sqlite", tmp_path / "plain.sqlite"
    _replay(demo, same, "--estimator", settings["estimator"], "--sensor-noise-m-s2", repr(settings["noise_m_s2"]),
            "--seat-ahead-m", repr(settings["seat_ahead_m"]), "--wheelbase-m", repr(settings["wheelbase_m"]))
    _replay(demo, plain)
    live = sqlite3.connect(demo / "segments.sqlite").execute(_PASSES).fetchall()
    again = sqlite3.connect(same).execute(_PASSES).fetchall()
    other = sqlite3.connect(plain).execute(_PASSES).fetchall()
    assert live and [r[:5] for r in again] == [r[:5] for r in live] == [r[:5] for r in other]
    recon = [(a[5], b[5], c[5]) for a, b, c in zip(live, again, other) if a[5] is not None]
    assert len(recon) > 0.8 * len(live)
    same_rel = [abs(b / a - 1) if b is not None else 1.0 for a, b, _ in recon]
    assert max(same_rel) < 0.01 and sum(r == 0 for r in same_rel) >= 0.95 * len(recon)
    # the seat read as if over the rear axle: the reconstruction ≈ 16 % low (docs/estimators.md)
    plain_rel = sorted(c / a - 1 for a, _, c in recon if c is not None)
    assert plain_rel[len(plain_rel) // 2] < -0.05


def test_replay_refuses_a_seat_it_cannot_invert(tmp_path: Path):
    archive = tmp_path / "archive"
    archive.mkdir()
    proc = run_cli("replay", str(archive), "--pipeline", "--network", "x.net", "--store", str(tmp_path / "s.sqlite"),
                   "--seat-ahead-m", "3", "--wheelbase-m", "5.9")
    assert proc.returncode == 2
