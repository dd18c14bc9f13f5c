"""Zenoh session configuration for edge processes (client) and the embedded router.

Everything stays on the endpoints we are given: multicast and gossip scouting are off, so a test on
127.0.0.1 never talks to anything else on the network.
"""

from __future__ import annotations

import json
from typing import Iterable

import zenoh

from busride.errors import UserError

_PROTOCOLS = ("tcp/", "udp/", "tls/", "quic/", "ws/", "unixsock-stream/")


def check_endpoint(ep: str) -> str:
    """Accept ``proto/host:port`` (what zenoh calls a locator); raise UserError naming the endpoint."""
    if not isinstance(ep, str) or not ep.startswith(_PROTOCOLS):
        raise UserError(f"endpoint {ep!r} must look like tcp/127.0.0.1:7447 (protocol/host:port)")
    if not ep.startswith("unixsock-stream/"):
        host_port = ep.split("/", 1)[1].split("#", 1)[0]
        host, sep, port = host_port.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise UserError(f"endpoint {ep!r}: expected host:port with a port in 1..65535")
    return ep


def _base(mode: str) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    return c


def client_config(endpoints: Iterable[str]) -> zenoh.Config:
    """A client session connecting to one or more routers (it fails over between them)."""
    eps = [check_endpoint(e) for e in endpoints]
    if not eps:
        raise UserError("no --connect endpoint given (e.g. --connect tcp/127.0.0.1:7447)")
    c = _base("client")
    c.insert_json5("connect/endpoints", json.dumps(eps))
    return c


def router_config(listen: Iterable[str], connect: Iterable[str] = ()) -> zenoh.Config:
    """A router listening on ``listen`` (and optionally peering with other routers)."""
    eps = [check_endpoint(e) for e in listen]
    if not eps:
        raise UserError("no --listen endpoint given (e.g. --listen tcp/127.0.0.1:7447)")
    c = _base("router")
    c.insert_json5("listen/endpoints", json.dumps(eps))
    conn = [check_endpoint(e) for e in connect]
    if conn:
        c.insert_json5("connect/endpoints", json.dumps(conn))
    # A router must not die because a peer router is not up yet.
    c.insert_json5("connect/exit_on_failure", "false")
    c.insert_json5("listen/exit_on_failure", "true")
    return c
