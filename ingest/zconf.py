"""Zenoh session configuration for ingest and replay (loopback-safe: no multicast, no gossip).

`--connect EP…` makes a client of the routers given; `--listen EP…` makes a peer that buses (or a
router) connect to. Scouting is off so that a process only talks to the endpoints it was given.
(The edge branch has an equivalent helper; this one keeps ingest independent of edge/.)
"""

from __future__ import annotations

import json
from typing import Iterable

from busride.errors import UserError

_PROTOCOLS = ("tcp/", "udp/", "tls/", "quic/", "ws/", "unixsock-stream/")


def check_endpoint(ep: str) -> str:
    if not isinstance(ep, str) or not ep.startswith(_PROTOCOLS):
        raise UserError(f"endpoint {ep!r} must look like tcp/127.0.0.1:7447 (protocol/host:port)")
    if not ep.startswith("unixsock-stream/"):
        host, sep, port = ep.split("/", 1)[1].split("#", 1)[0].rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise UserError(f"endpoint {ep!r}: expected host:port with a port in 1..65535")
    return ep


def session_config(connect: Iterable[str] = (), listen: Iterable[str] = ()):
    import zenoh

    conn = [check_endpoint(e) for e in connect or ()]
    lst = [check_endpoint(e) for e in listen or ()]
    if not conn and not lst:
        raise UserError("give --connect ENDPOINT (a router) or --listen ENDPOINT (e.g. tcp/127.0.0.1:7447)")
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("client" if conn and not lst else "peer"))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    if conn:
        c.insert_json5("connect/endpoints", json.dumps(conn))
        c.insert_json5("connect/exit_on_failure", "false")  # routers may come up after us: keep retrying
    if lst:
        c.insert_json5("listen/endpoints", json.dumps(lst))
    return c


def open_session(connect: Iterable[str] = (), listen: Iterable[str] = ()):
    import zenoh

    cfg = session_config(connect, listen)
    try:
        return zenoh.open(cfg)
    except Exception as exc:  # zenoh raises ZError with the reason (port in use, unreachable, ...)
        raise UserError(f"cannot open a Zenoh session (connect={list(connect or ())}, listen={list(listen or ())}): {exc}") from None
