"""`busride run`: one process of the production deployment, assembled from one TOML file.

Roles (any combination in one process, see docs/deploy.md), each in its own module:

* **worker** (``[ingest]`` + ``[pipeline]``, `busride.app.worker`): ingest of its shard of the
  fleet's key space handing typed records to the pipeline stage; crash recovery by replaying its
  own archive.
* **publishing worker** (``publish_passes = true``): its passes also go to the aggregator as
  numbered batches, re-sent until confirmed (`busride.app.passbatch`).
* **aggregator** (``[aggregator] enabled``, `busride.app.aggregator`): the one segment store of a
  scaled-out deployment; recomputes the touched segments' aggregates from their stored passes (so
  the map is the same whichever worker saw which bus).
* **map**: whichever store this process has (the pipeline's, unless it publishes, or the
  aggregator's, or ``[map] store``: a map-only process reading the shared PostgreSQL store the workers
  write) is served on ``busride/v1/map/**`` and rewritten as GeoJSON/HTML every ``map.every_s``.

Health: ``busride/v1/status/<worker>`` answers JSON counters (`busride.app.status`); an INFO line
every ``status.every_s``. This module only opens the session, assembles the parts, ticks and stops
them in data order.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from typing import Any, Callable

from busride.app.aggregator import Aggregator
from busride.app.config import RunConfig
from busride.app.loaders import load_calibration, load_network
from busride.app.passbatch import PassPublisher
from busride.app.stagetimes import StageTimes, TimedStore
from busride.app.status import StatusQueryable, short_status
from busride.app.worker import Worker, mkparent, shard_exprs
from busride.core.errors import UserError

log = logging.getLogger("busride.app.run")


def open_session(cfg: RunConfig) -> Any:
    """The process's one Zenoh session: a client of the routers, or a peer (``[zenoh] mode``)."""
    from busride.app.config import zenoh_security
    from busride.ingest.zconf import open_session as open_client

    sec = zenoh_security(cfg)  # mTLS / --zenoh-config from [zenoh] (docs/security.md)
    if cfg.zenoh.mode == "client":
        return open_client(cfg.zenoh.connect, (), sec)
    # peer: listen where told and also connect to the given peers/routers
    import zenoh
    from busride.ingest.zconf import session_config

    c = session_config((), cfg.zenoh.listen or (), sec)
    if cfg.zenoh.connect:
        c.insert_json5("connect/endpoints", json.dumps(cfg.zenoh.connect))
    try:
        return zenoh.open(c)
    except Exception as exc:
        raise UserError(f"cannot open a Zenoh session: {exc}") from None


class Runner:
    """Everything ``busride run`` starts for one config; ``start()``, then ``stop()`` (idempotent)."""

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        self.session: Any = None
        self.worker: Worker | None = None
        self.aggregator: Aggregator | None = None
        self.map_store: Any = None     # the store the map is made from (pipeline's or aggregator's)
        self.http: Any = None          # the live map's HTTP server ([aggregator] http)
        self._stores: list[Any] = []
        self._closers: list[Callable[[], None]] = []
        self.started_at = time.time()
        self.last_map_at = 0.0
        self.maps_written = 0
        self._stopped = False
        self._lock = threading.Lock()

    # the worker's parts, for the roles, the status and the tests
    @property
    def ingest(self) -> Any:
        return self.worker.ingest if self.worker else None

    @property
    def stage(self) -> Any:
        return self.worker.stage if self.worker else None

    @property
    def publisher(self) -> PassPublisher | None:
        return self.worker.publisher if self.worker else None

    # -- wiring ---------------------------------------------------------------------------------
    def start(self) -> "Runner":
        cfg = self.cfg
        network = load_network(cfg, cfg.pipeline.network, "[pipeline]") if cfg.pipeline.enabled else None
        tables = load_calibration(cfg) if cfg.pipeline.enabled else {}
        self.session = open_session(cfg)
        if cfg.pipeline.enabled or cfg.ingest.enabled:
            self.worker = Worker(cfg, self.session)
        if cfg.pipeline.enabled:
            w = self.worker
            w.start_pipeline(network, tables)
            if w.store is not None:
                self._stores.append(w.store)
            if w.publisher is not None:
                self._closers.append(w.publisher.close)
            else:
                self.map_store = w.store
        if cfg.aggregator.enabled:
            self._start_aggregator(network)
        if cfg.map.store:  # a map-only process: the shared PostgreSQL store the workers write
            from busride.storage.segments import open_store

            self.map_store = open_store(cfg.map.store)
            self._stores.append(self.map_store)
        if cfg.ingest.enabled:
            self.worker.start_ingest()
        if self.map_store is not None and cfg.map.serve_queryable:
            from busride.pipeline.passes import serve_map_queryable

            map_store = self.map_store
            if getattr(map_store, "url", None):  # PostgreSQL: the queryable's own connection (zenoh threads)
                from busride.storage.segments import open_store

                map_store = open_store(map_store.url)
                self._stores.append(map_store)
            mq = serve_map_queryable(self.session, map_store)
            self._closers.append(mq.close)
        if self.map_store is not None and cfg.aggregator.http:
            self._serve_http()
        if cfg.status.serve_queryable:
            sq = StatusQueryable(self.session, cfg.worker, self.status)
            self._closers.append(sq.close)
        log.info("busride run %s: %s", cfg.worker, ", ".join(self.roles()))
        return self

    def _start_aggregator(self, network: Any) -> None:
        from busride.pipeline.passes import segments_from_network
        from busride.storage.segments import open_store

        cfg = self.cfg
        agg_net = network if not cfg.aggregator.network else load_network(cfg, cfg.aggregator.network, "[aggregator]")
        if agg_net is None:
            agg_net = load_network(cfg, cfg.pipeline.network, "[aggregator]")
        self.aggregator_times = StageTimes()  # its store writes and the map latency (status "aggregator")
        store = TimedStore(open_store(mkparent(cfg.path(cfg.aggregator.store))), self.aggregator_times)  # SQLite only (config check)
        self._stores.append(store)
        from busride.core.csvinput import read_survey

        segments = segments_from_network(agg_net)
        store.upsert_segments(segments)
        if not cfg.aggregator.workers:
            log.warning("[aggregator] workers is empty: accepting pass batches from any worker (list them: docs/security.md)")
        self.aggregator = Aggregator(self.session, store, cfg.aggregator.min_passes, tuple(cfg.aggregator.workers),
                                     {s.segment_id for s in segments},
                                     calibration=load_calibration(cfg) if cfg.pipeline.calibration else None,
                                     fleet_gains_s=cfg.aggregator.fleet_gains_s,
                                     fleet_bootstrap=cfg.aggregator.fleet_bootstrap,
                                     fleet_survey=read_survey(str(cfg.path(cfg.aggregator.fleet_survey)))
                                     if cfg.aggregator.fleet_survey else None,
                                     fleet_survey_se=cfg.aggregator.fleet_survey_se)
        self._closers.append(self.aggregator.close)
        self.map_store = store

    def _serve_http(self) -> None:
        from busride.app.mapserver import serve_store
        from busride.storage.segments import open_store

        # each request its own connection (SQLite WAL: reads while we write; PostgreSQL: MVCC)
        spec = getattr(self.map_store, "url", None) or self.map_store.path
        self.http = serve_store(lambda: open_store(spec, must_exist=True), self.cfg.aggregator.http,
                                self.cfg.aggregator.http_allow_remote)
        self._closers.append(self.http.close)

    def roles(self) -> list[str]:
        r = []
        if self.ingest is not None:
            r.append(f"ingest on {' '.join(self.shard())}")
        if self.stage is not None:
            r.append("pipeline" + (" (publishing passes)" if self.publisher else ""))
        if self.aggregator is not None:
            r.append("aggregator")
        if self.map_store is not None:
            r.append(f"map -> {self.cfg.path(self.cfg.map.out_dir)}")
        if self.http is not None:
            r.append(f"live map on {self.http.url}")
        return r

    def shard(self) -> list[str]:
        return shard_exprs(self.cfg)

    # -- periodic work (main thread) -------------------------------------------------------------
    def tick(self) -> None:
        if self.publisher is not None:
            self.publisher.resend_due()
        every = self.cfg.map.every_s
        if self.map_store is not None and every > 0 and time.monotonic() - self.last_map_at >= every:
            self.write_map()

    def write_map(self) -> None:
        from busride.pipeline.passes import write_map
        from busride.storage.segments import open_store

        self.last_map_at = time.monotonic()
        # our own connection: the store's writer lives on another thread
        with open_store(self._map_spec()) as st:
            write_map(st, self.cfg.path(self.cfg.map.out_dir))
        self.maps_written += 1

    def _map_spec(self) -> Any:
        """Where the map's own connection goes: the map store's file or database URL."""
        return getattr(self.map_store, "url", None) or self.map_store.path

    def status(self) -> dict[str, Any]:
        s: dict[str, Any] = {"worker": self.cfg.worker, "roles": self.roles(), "uptime_s": round(time.time() - self.started_at, 1)}
        if self.worker is not None:
            s.update(self.worker.status())
        if self.aggregator is not None:
            s["aggregator"] = dict(self.aggregator.counters, workers=dict(self.aggregator.workers),
                                   queued=self.aggregator.queued, fleet=dict(self.aggregator.fleet),
                                   timing=self.aggregator_times.snapshot())
        if self.map_store is not None:
            s["map"] = {"maps_written": self.maps_written, "out_dir": str(self.cfg.path(self.cfg.map.out_dir))}
        return s

    # -- shutdown -------------------------------------------------------------------------------
    def stop(self) -> dict[str, Any]:
        """Final flush, in data order: ingest (drain, durable, acks) → pipeline (open passes) →
        publisher (wait for confirmations) → aggregator (drain) → map. Idempotent."""
        with self._lock:
            if self._stopped:
                return self.status()
            self._stopped = True
        if self.worker is not None:
            self.worker.drain()
        final = self.status()
        for close in reversed(self._closers):
            try:
                close()
            except Exception as exc:
                log.debug("close: %s", exc)
        if self.map_store is not None:
            try:
                self.write_map()
            except Exception as exc:
                log.error("final map not written: %s", exc)
        for st in self._stores:
            st.close()
        if self.session is not None:
            self.session.close()
        final["map"] = {"maps_written": self.maps_written} if self.map_store is not None else None
        return final


def run_until(cfg: RunConfig, stop: threading.Event, on_ready: Callable[[Runner], None] | None = None) -> dict[str, Any]:
    """Start, tick and log until ``stop`` is set, then stop cleanly; returns the final status."""
    runner = Runner(cfg)
    try:
        runner.start()
        if on_ready is not None:
            on_ready(runner)
        last_log = time.monotonic()
        while not stop.wait(0.2):
            runner.tick()
            if cfg.status.every_s > 0 and time.monotonic() - last_log >= cfg.status.every_s:
                last_log = time.monotonic()
                log.info("status %s", json.dumps(short_status(runner.status())))
    finally:
        final = runner.stop()
    return final
