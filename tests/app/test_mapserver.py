"""The live map over real HTTP on loopback: the API (segments with since/bbox, priorities, buses), its
refusals, `busride map --serve` as a real process, the live page in a real headless Chromium, and
the page following a running `busride run` (router + ingest/pipeline/aggregator + a simulated fleet)."""

from __future__ import annotations

import csv
import io
import json
import re
import time
import urllib.error
import urllib.request

import pytest

from busride.app.mapserver import MapServer, is_loopback, parse_bind
from busride.core.errors import UserError
from busride.storage.segments import PassRecord, SegmentStore
from tests.browser_support import Browser, need_browser
from tests.conftest import free_tcp_port
from tests.passes_store import populated_store
from tests.topology_support import Proc, grid_network, router, write_config


def _get(url: str) -> tuple[int, dict, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


@pytest.fixture
def served(tmp_path):
    populated_store(tmp_path / "s.db").close()
    srv = MapServer(lambda: SegmentStore(tmp_path / "s.db"), "127.0.0.1", 0, poll_s=0.5).start()
    try:
        yield srv, tmp_path / "s.db"
    finally:
        srv.close()


def test_bind_is_loopback_unless_allowed():
    assert parse_bind("127.0.0.1:8080") == ("127.0.0.1", 8080)
    assert parse_bind("[::1]:0") == ("::1", 0)
    assert parse_bind("localhost:9") == ("localhost", 9)
    assert is_loopback("127.1.2.3") and not is_loopback("10.0.0.1")
    for bad in ("0.0.0.0:8080", "192.168.1.5:80", "[::]:8080", "example.org:80"):
        with pytest.raises(UserError, match="not a loopback address"):
            parse_bind(bad)
    assert parse_bind("0.0.0.0:8080", allow_remote=True) == ("0.0.0.0", 8080)
    for bad in ("8080", "127.0.0.1:http", "127.0.0.1:70000"):
        with pytest.raises(UserError):
            parse_bind(bad)


def test_api_segments_priorities_buses(served):
    srv, db = served
    st, h, body = _get(srv.url + "api/segments.geojson")
    assert st == 200 and h["Content-Type"] == "application/geo+json" and h["Cache-Control"] == "no-store"
    assert "connect-src 'self'" in h["Content-Security-Policy"]
    fc = json.loads(body)
    assert len(fc["features"]) == 20 and fc["meta"]["passes"] == 76
    p3 = next(f["properties"] for f in fc["features"] if f["id"] == "seg003")
    assert p3["passes"] == 5 and len(p3["pass_t"]) == 5 and len(p3["pass_iri"]) == 5
    # bbox: segments i = 0..4 start west of 103.8044 (seg i spans 103.80 + 0.0009·[i, i+1])
    _, _, body = _get(srv.url + "api/segments.geojson?bbox=103.79,1.29,103.8044,1.31")
    assert sorted(f["id"] for f in json.loads(body)["features"]) == [f"seg{i:03d}" for i in range(5)]
    # since: nothing changed after updated_to … until a pass lands on seg016
    upd = fc["meta"]["updated_to"]
    _, _, body = _get(srv.url + f"api/segments.geojson?since={upd + 1e-3}")
    assert json.loads(body)["features"] == []
    from busride.pipeline.passes.aggregate import aggregate_passes, finalize
    from busride.storage.segments import AggregateRecord
    with SegmentStore(db) as s:
        s.upsert_passes([PassRecord("seg016", "bus7", 1_702_000_000 * 10**9, 1_702_000_010 * 10**9, "default", 40.0, 1.0,
                                    1.0, 1.0, 0.1, 0.5, 0.5, 3.0, 0.4, "", "", ())])
        agg = aggregate_passes(s.passes("seg016"))["seg016"]
        s.upsert_aggregates([AggregateRecord("seg016", finalize(agg))])
    _, _, body = _get(srv.url + f"api/segments.geojson?since={upd + 1e-3}")
    ch = json.loads(body)
    assert [f["id"] for f in ch["features"]] == ["seg016"] and ch["features"][0]["properties"]["passes"] == 1
    # the whole-store answer is not served stale from its cache
    _, _, body = _get(srv.url + "api/segments.geojson")
    assert json.loads(body)["meta"]["passes"] == 77

    st, h, body = _get(srv.url + "api/priorities.csv")
    rows = list(csv.DictReader(io.StringIO(body.decode())))
    assert st == 200 and h["Content-Type"].startswith("text/csv") and rows[0]["segment_id"] == "seg014"
    st, _, body = _get(srv.url + "api/buses.json")
    buses = {b["bus_id"]: b for b in json.loads(body)["buses"]}
    assert st == 200 and set(buses) == {"bus0", "bus1", "bus2", "bus7", "bus9"}
    assert buses["bus9"]["passes"] == 0 and buses["bus7"]["last_segment"] == "seg016"   # usable passes
    assert buses["bus9"]["passes_total"] >= 1 and buses["bus9"]["gain"] == 1.0 and buses["bus9"]["drift_alarm"] is False
    # once a fleet calibration wrote the per-bus table, its rows are served (the export's fields)
    from busride.pipeline.passes.exports import column_names
    from busride.storage.segments import BusRecord
    with SegmentStore(db) as s:
        s.replace_buses([BusRecord("bus7", 1.07, 1.02, 1.12, 5, 3, True, 1_800_000_000 * 10**9, ("gps_poor",))])
    _, _, body = _get(srv.url + "api/buses.json")
    b7 = {b["bus_id"]: b for b in json.loads(body)["buses"]}["bus7"]
    assert set(column_names("buses")) <= set(b7) and b7["gain"] == 1.07 and b7["drift_alarm"] is True
    assert b7["drift_at"] == "2027-01-15T08:00:00.000Z" and b7["health"] == ["gps_poor"] and b7["last_segment"] == "seg016"


def test_api_refusals(served):
    srv, _ = served
    assert _get(srv.url + "api/segments.geojson?since=abc")[0] == 400
    st, _, body = _get(srv.url + "api/segments.geojson?bbox=1,2")
    assert st == 400 and b"W,S,E,N" in body
    assert _get(srv.url + "api/segments.geojson?bbox=5,0,1,1")[0] == 400
    assert _get(srv.url + "../etc/passwd")[0] == 404
    st, _, body = _get(srv.url + "nope")
    assert st == 404 and b"/api/segments.geojson" in body
    req = urllib.request.Request(srv.url + "api/buses.json", data=b"x", method="POST")
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(req, timeout=10)
    assert e.value.code == 405


def test_cli_map_serve_real_process(tmp_path, cli):
    populated_store(tmp_path / "s.db").close()
    r = cli("map", "--store", str(tmp_path / "s.db"), "--serve", "0.0.0.0:8080")
    assert r.returncode == 2 and "not a loopback address" in r.stderr and "--allow-remote" in r.stderr
    r = cli("map", "--store", str(tmp_path / "s.db"))
    assert r.returncode == 2 and "--serve" in r.stderr
    port = free_tcp_port()
    p = Proc("mapserve", ["map", "--store", str(tmp_path / "s.db"), "--serve", f"127.0.0.1:{port}"], tmp_path)
    try:
        p.start("serving the map on")
        st, h, body = _get(f"http://127.0.0.1:{port}/")
        assert st == 200 and h["Content-Type"].startswith("text/html") and re.search(rb'"live": *true', body)
        assert p.term(30) == 0 and "stopped by SIGTERM" in p.text()
    finally:
        p.cleanup()


def test_live_page_in_chromium(served, tmp_path):
    """The live page loads from the server, draws, and picks up a new pass by polling."""
    exe = need_browser()
    srv, db = served
    with Browser(exe, tmp_path / "profile") as b:
        page = b.page(srv.url)
        page.wait_for("document.body.dataset.ready === '1'", timeout=60)
        assert int(page.js("document.getElementById('drawn').textContent")) == 20
        assert page.js("__state.feats.get('seg016').properties.passes") == 0
        with SegmentStore(db) as s:
            from busride.pipeline.passes.aggregate import aggregate_passes, finalize
            from busride.storage.segments import AggregateRecord
            s.upsert_passes([PassRecord("seg016", "bus7", 1_702_000_000 * 10**9, 1_702_000_010 * 10**9, "default", 40.0,
                                        1.0, 1.0, 1.0, 0.1, 0.5, 0.5, 3.0, 0.4, "", "", ())])
            s.upsert_aggregates([AggregateRecord("seg016", finalize(aggregate_passes(s.passes("seg016"))["seg016"]))])
        t0 = time.monotonic()
        page.wait_for("__state.feats.get('seg016').properties.passes === 1 && __state.view.get('seg016').cls === 'few'",
                      timeout=10)
        assert time.monotonic() - t0 < 5  # polled every 0.5 s
        hosts = {u.split("/")[2] for u in page.requests if u.startswith("http")}
        assert hosts == {f"127.0.0.1:{srv.port}"}, page.requests  # nothing but its own server
        assert not page.console_errors, page.console_errors


# ---- against a running `busride run` fed by a fleet -------------------------------------------------
def test_live_map_follows_busride_run(tmp_path, cli):
    exe = need_browser()
    net = grid_network(tmp_path / "grid.net")
    ep, port = f"tcp/127.0.0.1:{free_tcp_port()}", free_tcp_port()
    cfg = write_config(tmp_path / "run.toml", "live", zenoh={"connect": [ep]}, fleet={"name": "sim"},
                       ingest={"max_past_s": 1e9, "start_hold_s": 1.0, "flush_s": 0.2, "archive_dir": "archive",
                               "state_dir": "state"},
                       pipeline={"network": str(net), "store": "local.sqlite", "publish_passes": True, "resend_s": 2.0},
                       aggregator={"enabled": True, "store": "segments.sqlite", "http": f"127.0.0.1:{port}"},
                       map={"out_dir": "map", "every_s": 0.0}, status={"every_s": 2.0})
    procs = [router("router", tmp_path, ep), Proc("run", ["run", "--config", str(cfg)], tmp_path)]
    try:
        procs[0].start("listening")
        procs[1].start("live map on http://127.0.0.1", timeout=60)
        url = f"http://127.0.0.1:{port}/"
        with Browser(exe, tmp_path / "profile") as b:
            page = b.page(url)
            page.wait_for("document.body.dataset.ready === '1'", timeout=60)
            n_segments = page.js("__state.feats.size")
            assert n_segments > 20 and page.js("[...__state.feats.values()].every(f => !f.properties.passes_total)")
            fleet = Proc("fleet", ["fleet", "--connect", ep, "--buses", "2", "--duration", "60", "--time-scale", "4",
                                   "--seed", "7", "--network", str(net), "--fleet", "sim", "--spool",
                                   str(tmp_path / "spool")], tmp_path)
            procs.append(fleet)
            fleet.start()
            # the first pass the server knows of, then the page showing it: within a few polls
            deadline = time.monotonic() + 90
            while json.loads(_get(url + "api/segments.geojson")[2])["meta"]["passes"] == 0:
                assert time.monotonic() < deadline, procs[1].text()[-3000:]
                assert fleet.proc.poll() is None or fleet.proc.returncode == 0, fleet.text()[-2000:]
                time.sleep(0.2)
            t_server = time.monotonic()
            page.wait_for("[...__state.feats.values()].some(f => f.properties.passes_total > 0)", timeout=15)
            lag = time.monotonic() - t_server   # printed, not asserted: a slow machine is no bug (poll_s 2)
            # the status line is its own poll: wait for it too (read once it raced the page: CI, 2026-12-24)
            page.wait_for("/live · [12] buses/.test(document.getElementById('live').textContent)", timeout=15)
            assert not page.console_errors, page.console_errors
            print(f"live map: a pass in the store is on the page {lag:.2f} s later")
        assert procs[1].term(60) == 0
    finally:
        for p in reversed(procs):
            p.cleanup()


def test_run_config_http_option(tmp_path):
    from busride.app.config import load_config
    base = 'worker = "w"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n[ingest]\nenabled = false\n[pipeline]\nenabled = false\n'
    agg = base + '[aggregator]\nenabled = true\nnetwork = "n.net"\n'
    p = tmp_path / "a.toml"
    p.write_text(agg + 'http = "127.0.0.1:8080"\n')
    assert load_config(p).aggregator.http == "127.0.0.1:8080"
    p.write_text(agg + 'http = "0.0.0.0:8080"\n')
    with pytest.raises(UserError, match=r"\[aggregator\]: http .*not a loopback address"):
        load_config(p)
    p.write_text(agg + 'http = "0.0.0.0:8080"\nhttp_allow_remote = true\n')
    assert load_config(p).aggregator.http_allow_remote
    p.write_text(agg + 'http = "127.0.0.1:x"\n')
    with pytest.raises(UserError, match="not a number"):
        load_config(p)
    # a publishing worker keeps no map store: nothing to serve
    p.write_text('worker = "w"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n[pipeline]\nnetwork = "n.net"\n'
                 'publish_passes = true\n[aggregator]\nhttp = "127.0.0.1:8080"\n')
    with pytest.raises(UserError, match="does not keep"):
        load_config(p)
