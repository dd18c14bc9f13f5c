"""Sensor health through `busride run` as real processes: a router, one worker (ingest + pipeline +
store), `busride fleet` with injected faults; the worker's `busride status`, its log and the store's
per-bus table name the faulty buses and only them."""

from __future__ import annotations

import json
from pathlib import Path

from tests.conftest import free_tcp_port
from tests.topology_support import Proc, grid_network, router, write_config


def test_faulty_sensors_in_status_log_and_per_bus_table(tmp_path: Path, cli):
    d = tmp_path
    net = grid_network(d / "grid.net")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs: list[Proc] = []
    try:
        r = router("router", d, ep)
        procs.append(r)
        r.start("listening")
        cfg = write_config(d / "solo.toml", "solo", zenoh={"connect": [ep]}, fleet={"name": "sim"},
                           ingest={"max_past_s": 1e9, "start_hold_s": 1.0, "flush_s": 0.2, "gap_timeout_s": 60.0,
                                   "archive_dir": "solo/archive", "state_dir": "solo/state"},
                           pipeline={"network": str(net), "store": "solo/segments.sqlite"},
                           map={"serve_queryable": False}, status={"every_s": 2.0})
        w = Proc("solo", ["run", "--config", str(cfg)], d)
        procs.append(w)
        w.start("running")
        f = Proc("fleet", ["fleet", "--connect", ep, "--buses", "5", "--duration", "200", "--time-scale", "0", "--seed", "4",
                           "--network", str(net), "--fleet", "sim", "--spool", str(d / "spool"), "--wait-confirmed", "120",
                           "--fault", "bus001:jitter@1", "--fault", "bus003:dropout@10"], d)
        procs.append(f)
        f.start()
        assert f.wait(300) == 0, f.text()[-3000:]
        w.wait_log("sensor health sample_dropouts", timeout=120)
        st = json.loads(cli("status", "--connect", ep, "--format", "json", check=True).stdout)
        assert st["solo"]["pipeline"]["sensor_health"] == {"bus001": ["rate_jitter"], "bus003": ["sample_dropouts"]}
        log = w.text()
        assert "bus bus001: sensor health rate_jitter" in log and "bus bus003: sensor health sample_dropouts" in log
        assert w.term() == 0
        rows = json.loads(cli("export", "buses", "--store", str(d / "solo" / "segments.sqlite"), "--format", "json",
                              check=True).stdout)
        rows = rows["buses"] if isinstance(rows, dict) else rows
        sample = {"clipping", "gps_fix_gaps", "gps_hdop", "gps_outliers", "mount_resonance", "rate_jitter", "sample_dropouts"}
        assert {b["bus_id"]: sorted(set(b["health"]) & sample) for b in rows if set(b["health"]) & sample} == {
            "bus001": ["rate_jitter"], "bus003": ["sample_dropouts"]}
    finally:
        for p in reversed(procs):
            p.cleanup()
