"""The status queryable over real Zenoh peers on loopback: one or every worker answers with its
counters, a wildcard query names each worker, a snapshot that fails is an error reply (not a hang),
and the one-line summary keeps what an operator watches."""

from __future__ import annotations

import json
import time

from busride.app.status import StatusQueryable, query_status, short_status
from tests.conftest import free_tcp_port


def _session(listen: str | None = None, connect: str | None = None):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return zenoh.open(conf)


STATUS = {
    "worker": "w1", "roles": ["ingest on busride/v1/sim/**", "pipeline"], "uptime_s": 3.0,
    "ingest": {"counters": {"received": 10, "archived_accel": 6, "archived_gps": 3, "duplicate": 1, "acks_sent": 4},
               "quarantined": {"non_finite": 2, "bad_key": 1}, "gaps": 1, "streams": 4},
    "pipeline": {"messages": 9, "ignored": 0, "passes": 2, "replayed": 0, "last_event_time_ns": 1, "lag_s": 0.5},
}


def test_short_status_keeps_the_watched_counters():
    assert short_status(STATUS) == {
        "worker": "w1",
        "ingest": {"received": 10, "archived_accel": 6, "archived_gps": 3, "duplicate": 1, "queue_full": 0,
                   "quarantined": 3, "gaps": 1},
        "pipeline": {"messages": 9, "passes": 2, "lag_s": 0.5},
    }


def test_short_status_names_the_buses_whose_sensor_is_flagged():
    s = {**STATUS, "pipeline": {**STATUS["pipeline"], "sensor_health": {"bus003": ["rate_jitter"]}}}
    assert short_status(s)["pipeline"] == {"messages": 9, "passes": 2, "lag_s": 0.5, "sensor_health": {"bus003": ["rate_jitter"]}}
    healthy = {**STATUS, "pipeline": {**STATUS["pipeline"], "sensor_health": {}}}
    assert "sensor_health" not in short_status(healthy)["pipeline"]    # nothing to say: the line stays short


def test_status_queryable_over_zenoh():
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    srv, cli = _session(listen=ep), _session(connect=ep)
    calls = {"n": 0}

    def broken() -> dict:
        calls["n"] += 1
        raise KeyError("counter gone")

    qs = [StatusQueryable(srv, "w1", lambda: STATUS), StatusQueryable(srv, "w2", lambda: {"worker": "w2", "roles": []}),
          StatusQueryable(srv, "w3", broken)]
    try:
        found: dict = {}
        end = time.monotonic() + 10
        while time.monotonic() < end and len(found) < 2:
            found = query_status(cli, "*", timeout_s=2.0)
        assert sorted(found) == ["w1", "w2"]          # w3's error reply is not a status
        assert found["w1"] == STATUS and calls["n"] >= 1
        assert list(query_status(cli, "w2", timeout_s=2.0)) == ["w2"]
        errs = [r.err.payload.to_bytes().decode() for r in cli.get("busride/v1/status/w3", timeout=2.0) if r.ok is None]
        assert errs and errs[0].startswith("internal error:")
        assert query_status(cli, "nobody", timeout_s=0.5) == {}
    finally:
        for q in qs:
            q.close()
        cli.close()
        srv.close()
