"""`busride demo` end to end as a real process (router, fleet, ingest, archive, pipeline, map), then
the archive re-processed through the pipeline: the same store and map as the live run."""

from __future__ import annotations

import csv
import json
import math
import sqlite3
import time
from pathlib import Path

import pytest

from tests.conftest import run_cli


# one simulated start for every demo of this module (an hour ago, on the hour: inside ingest's window),
# so that the SQLite and PostgreSQL demos of the same seed are the same data
_START = time.strftime("%Y-%m-%dT%H:00:00Z", time.gmtime(time.time() - 3600))
DEMO_ARGS = ("--buses", "8", "--duration", "420", "--seed", "3", "--no-progress", "--calibration-profiles", "30",
             "--start", _START)


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "out"
    run_cli("demo", "--out", str(out), *DEMO_ARGS, check=True, timeout=900)
    return out


def test_demo_outputs_exist_and_validate(demo: Path):
    for name in ("archive", "segments.sqlite", "map/map.html", "map/segments.geojson", "priorities.csv",
                 "priorities.geojson", "passes.csv", "accuracy.txt", "accuracy.json", "truth/segments.csv",
                 "truth/passes.csv", "truth/params.json", "calibration.json", "summary.json"):
        assert (demo / name).exists(), name
    assert list((demo / "archive").glob("*.mcap"))

    fc = json.loads((demo / "map/segments.geojson").read_text())
    assert fc["type"] == "FeatureCollection" and fc["features"]
    measured = [f for f in fc["features"] if f["properties"].get("measured")]
    assert measured, "no segment reached the minimum number of passes"
    for f in fc["features"]:
        assert f["geometry"]["type"] == "LineString"
        for lon, lat in f["geometry"]["coordinates"]:
            assert 103.8 < lon < 103.9 and 1.3 < lat < 1.4  # Serangoon Gardens, WGS84 lon/lat order

    with open(demo / "priorities.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    for col in ("segment_id", "road_name", "direction", "chainage_from_m", "chainage_to_m", "length_m", "iri_m_per_km",
                "iri_ci_low_m_per_km", "iri_ci_high_m_per_km", "lta_class", "passes_usable", "buses", "first_seen_utc",
                "last_seen_utc", "priority_score", "rank"):
        assert col in rows[0], col
    assert [int(r["rank"]) for r in rows] == list(range(1, len(rows) + 1))

    summary = json.loads((demo / "summary.json").read_text())
    assert summary["counts"]["passes"] > 0 and summary["counts"]["usable_passes"] > 0
    assert summary["partial"] is False and summary["stopped_by"] is None  # ran to the end (an interrupted one: test_interrupt.py)
    # one count everywhere: the summary, priorities.csv, the map and accuracy.json agree on "measured"
    counts, acc = summary["counts"], json.loads((demo / "accuracy.json").read_text())
    assert counts["segments_measured"] == len(rows) == len(measured) == acc["map"]["segments_measured"]
    assert counts["segments_compared"] == acc["segments_compared"] <= counts["segments_measured"]
    assert acc["min_passes"] == counts["min_passes"] == measured[0]["properties"]["min_passes"]

    # The archive holds every bus's streams, nothing quarantined.
    info = json.loads(run_cli("archive", "info", str(demo / "archive"), "--format", "json", check=True).stdout)
    assert len(info["buses"]) == 8
    assert not info.get("quarantined"), info.get("quarantined")


def test_demo_accuracy_against_ground_truth(demo: Path):
    acc = json.loads((demo / "accuracy.json").read_text())
    e = acc["estimators"]
    assert list(e) == ["reconstruction", "ratio_model", "ratio_table8", "oracle_true_bri"]
    # like for like: every row on the same segments (and the same passes)
    assert acc["segments_compared"] >= 3 and all(v["segments"] == acc["segments_compared"] for v in e.values())
    recon, model, oracle = e["reconstruction"], e["ratio_model"], e["oracle_true_bri"]
    assert math.isfinite(recon["median_abs_err"]) and 0 <= recon["interval_coverage_90"] <= 1
    # The ranking of roughness is right: rough roads are found. (≈ 10 segments: one swapped pair moves ρ
    # by ≈ 0.06; against the continuous-run truth the ratio's ρ is 0.79, its exact-BRI oracle's 0.86 — the
    # pipeline keeps the regression's ranking within 0.1.)
    assert recon["spearman_rho"] > 0.8
    assert model["spearman_rho"] > 0.7 and model["spearman_rho"] > oracle["spearman_rho"] - 0.1
    # The pipeline adds little to the BRI→IRI regression's own scatter (the oracle uses the true BRI).
    assert model["median_abs_err"] <= oracle["median_abs_err"] + 0.05
    # the reconstruction reads the whole signal: better than the ratio on the same (≥ 80 m) segments
    assert recon["median_abs_err"] < 0.10
    long = acc["strata"]["length_ge_80m"]
    if long["segments"] >= 3:
        assert long["estimators"]["reconstruction"]["median_abs_err"] < long["estimators"]["ratio_model"]["median_abs_err"]
    # The paper's field table reads these simulated (w = 2) roads low, as docs/calibration.md explains.
    assert e["ratio_table8"]["bias"] < 0


def test_replay_of_the_archive_reproduces_the_live_store(demo: Path, tmp_path: Path):
    store = tmp_path / "replayed.sqlite"
    run_cli("replay", str(demo / "archive"), "--pipeline", "--network", str(demo / "network.net"), "--store", str(store),
            "--calibration", str(demo / "calibration.json"), "--map-out", str(tmp_path / "map"), check=True, timeout=600)
    live, again = sqlite3.connect(demo / "segments.sqlite"), sqlite3.connect(store)
    for query in ("SELECT * FROM passes ORDER BY bus_id, segment_id, t_enter_ns",
                  "SELECT * FROM segments ORDER BY segment_id",
                  # updated_at is when this store computed the aggregate (processing time), not data
                  "SELECT segment_id, properties, iri_m_per_km, measured FROM aggregates ORDER BY segment_id"):
        a, b = live.execute(query).fetchall(), again.execute(query).fetchall()
        assert a and a == b, query

    def features(path: Path) -> list:
        fc = json.loads(path.read_text())
        for f in fc["features"]:
            f["properties"].pop("updated_at", None)
        return fc["features"]

    assert features(demo / "map/segments.geojson") == features(tmp_path / "map/segments.geojson")


def _features(path: Path) -> list:
    fc = json.loads(path.read_text())
    for f in fc["features"]:
        f["properties"].pop("updated_at", None)  # processing time, not data
    return fc["features"]


def _store_content(spec) -> dict:
    from dataclasses import asdict

    from busride.storage.segments import open_store

    with open_store(spec, must_exist=True) as st:
        return {"passes": [json.dumps(asdict(p), sort_keys=True) for p in st.passes()],
                "segments": [json.dumps(asdict(s), sort_keys=True) for s in st.segments()],
                "aggregates": [json.dumps([a.segment_id, a.properties], sort_keys=True) for a in st.aggregates()]}


def test_demo_on_postgresql_equals_the_sqlite_demo(demo: Path, tmp_path: Path, pg_url: str):
    """`busride demo --store postgresql://…`: the same segments, passes, aggregates, map, exports and
    accuracy table as the SQLite demo of the same seed."""
    out = tmp_path / "pg"
    run_cli("demo", "--out", str(out), *DEMO_ARGS, "--store", pg_url, check=True, timeout=900)
    assert not (out / "segments.sqlite").exists()
    want, got = _store_content(demo / "segments.sqlite"), _store_content(pg_url)
    for part in ("segments", "passes", "aggregates"):
        assert want[part] and got[part] == want[part], part
    for name in ("passes.csv", "priorities.csv", "priorities.geojson", "accuracy.txt"):
        assert (out / name).read_bytes() == (demo / name).read_bytes(), name
    assert _features(out / "map/segments.geojson") == _features(demo / "map/segments.geojson")
    assert json.loads((out / "summary.json").read_text())["files"]["store"] == pg_url
    # the commands read it too
    csv_out = run_cli("export", "passes", "--store", pg_url, check=True)
    assert csv_out.stdout.encode() == (demo / "passes.csv").read_bytes()
    acc = run_cli("accuracy", "--store", pg_url, "--truth", str(demo / "truth"), check=True)
    assert acc.stdout == run_cli("accuracy", "--store", str(demo / "segments.sqlite"), "--truth", str(demo / "truth"),
                                 check=True).stdout
    # a second demo into the same database is refused (it would mix two runs)
    again = run_cli("demo", "--out", str(tmp_path / "again"), "--buses", "1", "--duration", "10", "--store", pg_url)
    assert again.returncode == 2 and "already holds passes" in again.stderr


def test_replay_into_postgresql_reproduces_the_live_store(demo: Path, tmp_path: Path, pg_url: str):
    run_cli("replay", str(demo / "archive"), "--pipeline", "--network", str(demo / "network.net"), "--store", pg_url,
            "--calibration", str(demo / "calibration.json"), "--map-out", str(tmp_path / "map"), check=True, timeout=600)
    assert _store_content(pg_url) == _store_content(demo / "segments.sqlite")
    assert _features(tmp_path / "map/segments.geojson") == _features(demo / "map/segments.geojson")
    again = run_cli("replay", str(demo / "archive"), "--pipeline", "--network", str(demo / "network.net"), "--store", pg_url)
    assert again.returncode == 2 and "already holds passes" in again.stderr


def test_password_on_the_command_line_is_refused(pg_url: str, tmp_path: Path):
    r = run_cli("export", "passes", "--store", pg_url.replace("busride@", "busride:hunter2@"))
    assert r.returncode == 2 and "PGPASSFILE" in r.stderr and "hunter2" not in r.stderr + r.stdout
