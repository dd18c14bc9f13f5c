"""Health of a ``busride run`` process: the status queryable, asking it, and the one-line summary.

Every process answers ``busride/v1/status/<worker>`` (`busride.wire.worker_status_key`) with the
JSON of its counters; ``busride status`` asks ``busride/v1/status/*`` (or one worker) and prints
`short_status` of each reply; the process logs the same summary every ``status.every_s``.
"""

from __future__ import annotations

import json
import logging
from typing import Any, Callable

from busride import wire

log = logging.getLogger(__name__)


class StatusQueryable:
    """``busride/v1/status/<worker>``: the JSON of ``snapshot()``."""

    def __init__(self, session: Any, worker: str, snapshot: Callable[[], dict[str, Any]]) -> None:
        self.snapshot = snapshot
        self.key = wire.worker_status_key(worker)
        self._q = session.declare_queryable(self.key, self._handle)

    def _handle(self, query: Any) -> None:
        try:
            for attempt in range(3):  # counters are plain dicts other threads update: retry a torn copy
                try:
                    body = json.dumps(self.snapshot(), default=str).encode()
                    break
                except RuntimeError:
                    if attempt == 2:
                        raise
            # reply on our own key (the query may be a wildcard: `busride status` asks status/*)
            query.reply(self.key, body, encoding="application/json")
        except Exception as exc:
            log.exception("status query failed")
            query.reply_err(f"internal error: {exc}".encode())

    def close(self) -> None:
        self._q.undeclare()


def query_status(session: Any, worker: str = "*", timeout_s: float = 5.0) -> dict[str, dict[str, Any]]:
    """Ask every matching worker for its status: {worker: counters}."""
    out: dict[str, dict[str, Any]] = {}
    for reply in session.get(wire.worker_status_expr(worker), timeout=timeout_s):
        ok = getattr(reply, "ok", None)
        if ok is None:
            continue
        body = json.loads(ok.payload.to_bytes())
        out[str(body.get("worker") or str(ok.key_expr).rsplit("/", 1)[-1])] = body
    return out


def short_status(s: dict[str, Any]) -> dict[str, Any]:
    """The one-line INFO summary of a status: the counters an operator watches."""
    out: dict[str, Any] = {"worker": s["worker"]}
    if "ingest" in s:
        c = s["ingest"]["counters"]
        out["ingest"] = {k: c.get(k, 0) for k in ("received", "archived_accel", "archived_gps", "duplicate", "queue_full")}
        out["ingest"]["quarantined"] = sum(s["ingest"]["quarantined"].values())
        out["ingest"]["gaps"] = s["ingest"]["gaps"]
    if "pipeline" in s:
        out["pipeline"] = {k: s["pipeline"][k] for k in ("messages", "passes", "lag_s")}
        if s["pipeline"].get("sensor_health"):   # buses whose sensor the samples flag (docs/calibration.md)
            out["pipeline"]["sensor_health"] = s["pipeline"]["sensor_health"]
    if "publisher" in s:
        out["publisher"] = {k: s["publisher"][k] for k in ("passes", "unconfirmed", "resent")}
    if "aggregator" in s:
        out["aggregator"] = {k: s["aggregator"][k] for k in ("batches", "passes", "bad_batches")}
        fleet = s["aggregator"].get("fleet") or {}
        if fleet:  # the fleet cross-calibration: buses whose gain stepped (docs/calibration.md)
            out["aggregator"]["drift_alarms"] = list(fleet.get("drift_alarms", []))
    return out
