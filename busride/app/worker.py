"""A worker: ingest of its shard of the fleet's key space + the pipeline stage, wired together.

Ingest (`IngestService`, on the shard's list of key expressions) archives, dedupes and confirms;
every validated accel/gps message reaches the `PipelineStage` as a typed record through the batched
hand-off (`busride.app.handoff`) — ingest and pipeline never import each other; this module is
where they meet. With ``publish_passes`` the stage's passes also go to the aggregator
(`busride.app.passbatch.PassPublisher`; SQLite). With a ``postgresql://`` store the stage writes
its passes and the touched aggregates straight into the shared database (no pass-batch hop).

Crash recovery: the per-bus state (W_k filters, matcher, open passes) is rebuilt at start by
replaying the worker's own archive through the fresh stage (``replay_on_start``): the archive holds
exactly what ingest accepted, and what it had not confirmed the buses re-send. Replayed passes are
re-published; the aggregator's upsert makes that harmless.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from busride import wire
from busride.app.config import RunConfig
from busride.app.passbatch import PassPublisher
from busride.app.stagetimes import StageTimes, TimedArchive, TimedStore
from busride.core.errors import UserError
from busride.wire.records import GapEvent, Record

log = logging.getLogger(__name__)


def mkparent(p: Path) -> Path:
    """``p`` after creating its directory (a `UserError` naming it if that fails)."""
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{p.parent}: cannot create directory ({exc.strerror})") from None
    return p


def shard_exprs(cfg: RunConfig) -> list[str]:
    """The key expressions this worker's ingest takes: ``[fleet] shard``, or the whole fleet."""
    return list(cfg.fleet.shard) or [wire.fleet_expr(cfg.fleet.name)]


class _LagWatch:
    """The stage as the hand-off sees it, noting the newest event time for the status (lag)."""

    def __init__(self, worker: "Worker") -> None:
        self.worker = worker

    def on_messages(self, batch: list[Record]) -> None:
        newest = max((r.t_ns for r in batch), default=0)
        self.worker.last_event_t_ns = max(self.worker.last_event_t_ns, newest)
        t = time.thread_time()  # CPU of this thread: waiting for the GIL or a core is not the stage's cost
        try:
            self.worker.stage.on_messages(batch)
        finally:
            self.worker.times.add("pipeline", time.thread_time() - t)

    def on_gap(self, bus: str) -> None:
        self.worker.stage.on_gap(bus)


class Worker:
    """The ``[ingest]`` and ``[pipeline]`` parts of one ``busride run`` process (either may be off).

    `start_pipeline` first (so replay and the hand-off have a stage), then `start_ingest`; at
    shutdown `drain` hands everything on in data order. Stores and closers are the caller's to
    close (the process closes its parts in one order)."""

    def __init__(self, cfg: RunConfig, session: Any) -> None:
        self.cfg = cfg
        self.session = session
        self.stage: Any = None
        self.store: Any = None         # the stage's own segment store (None: passes only published)
        self.publisher: PassPublisher | None = None
        self.ingest: Any = None
        self.handoff: Any = None       # ingest → pipeline, batched
        self.replayed = 0
        self.last_event_t_ns = 0
        self.times = StageTimes()      # busy time per stage, segment exit → map latency (status "timing")

    # -- pipeline -------------------------------------------------------------------------------
    def start_pipeline(self, network: Any, tables: dict[str, Any]) -> None:
        from busride.pipeline.passes import PipelineStage
        from busride.storage.segments import open_store

        cfg = self.cfg
        if cfg.pipeline.store:
            spec = cfg.store_spec(cfg.pipeline.store)
            # PostgreSQL: the shared store, written directly by every worker (no pass-batch hop)
            self.store = TimedStore(open_store(mkparent(spec) if isinstance(spec, Path) else spec), self.times)
        if cfg.pipeline.publish_passes:
            self.publisher = PassPublisher(self.session, cfg.worker, cfg.pipeline.resend_s)
        self.stage = PipelineStage(network, tables, self.store, on_passes=self.publisher.publish if self.publisher else None,
                                   estimator=cfg.pipeline.estimator, noise_m_s2=cfg.pipeline.sensor_noise_m_s2,
                                   seat_ahead_m=cfg.pipeline.seat_ahead_m, wheelbase_m=cfg.pipeline.wheelbase_m)

    # -- ingest ---------------------------------------------------------------------------------
    def start_ingest(self) -> None:
        from busride.app.handoff import BatchedHandoff
        from busride.ingest.service import IngestService
        from busride.ingest.validate import Limits
        from busride.storage.archive import ArchiveBusy, ArchiveWriter

        cfg = self.cfg
        adir = cfg.path(cfg.ingest.archive_dir)
        try:
            archive = ArchiveWriter(adir, rotate_s=cfg.ingest.rotate_s, rotate_mb=cfg.ingest.rotate_mb)
        except ArchiveBusy as exc:
            raise UserError(f"[ingest] archive_dir {exc}") from None
        except OSError as exc:
            raise UserError(f"[ingest] archive_dir {adir}: {exc.strerror or exc}") from None
        for rep in archive.recovered:
            log.warning("archive recovery: %s", rep.line())
        archive = TimedArchive(archive, self.times)
        on_message = on_gap = None
        if self.stage is not None:
            if cfg.pipeline.replay_on_start:
                self.replay_archive(adir)
            self.handoff = BatchedHandoff(_LagWatch(self))
            on_message, on_gap = self.handoff.on_message, self.handoff.on_gap
        limits = Limits(max_past_s=cfg.ingest.max_past_s, max_future_s=cfg.ingest.max_future_s,
                        max_payload_bytes=cfg.ingest.max_message_bytes)
        roster = None
        if cfg.ingest.roster:
            from busride.ingest.roster import roster_buses

            roster = roster_buses(cfg.path(cfg.ingest.roster), cfg.fleet.name, "[ingest] roster")
        self.ingest = IngestService(
            self.session, shard_exprs(cfg), archive, on_message=on_message, on_gap=on_gap,
            state_dir=str(cfg.path(cfg.ingest.state_dir)), limits=limits, flush_interval_s=cfg.ingest.flush_s,
            gap_timeout_s=cfg.ingest.gap_timeout_s, start_hold_s=cfg.ingest.start_hold_s, ingest_id=cfg.worker,
            roster=roster)
        self.ingest.start()

    def replay_archive(self, adir: Path) -> None:
        """Per-bus pipeline state from this worker's own archive (what ingest accepted before)."""
        from busride.ingest.replay import iter_replay
        from busride.storage.archive import expand_paths

        files = [str(p) for p in expand_paths([str(adir)])] if any(adir.glob("*.mcap")) else []
        if not files:
            return
        t0 = time.monotonic()
        n = 0
        for ev in iter_replay(files, with_gaps=True):
            if isinstance(ev, GapEvent):
                if ev.stream in ("accel", "gps"):
                    self.stage.on_gap(ev.bus)
                continue
            rec = ev.record
            if rec is not None:
                self.last_event_t_ns = max(self.last_event_t_ns, rec.t_ns)
                self.stage.on_message(rec)
                n += 1
        self.replayed = n
        log.info("replayed %d archived messages from %d files into the pipeline in %.1f s", n, len(files), time.monotonic() - t0)

    # -- status and shutdown --------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        s: dict[str, Any] = {}
        if self.ingest is not None:
            s["ingest"] = self.ingest.stats()
        if self.stage is not None:
            lag = (time.time_ns() - self.last_event_t_ns) / 1e9 if self.last_event_t_ns else None
            s["pipeline"] = dict(self.stage.stats, replayed=self.replayed,
                                 last_event_time_ns=self.last_event_t_ns, lag_s=None if lag is None else round(lag, 3))
            s["pipeline"]["sensor_health"] = self.stage.health.unhealthy()   # {bus: flags}, docs/calibration.md
        if self.ingest is not None or self.stage is not None:
            s["timing"] = self.times.snapshot()
        if self.publisher is not None:
            s["publisher"] = dict(self.publisher.counters, unconfirmed=self.publisher.unconfirmed, run=self.publisher.run_id)
        return s

    def drain(self) -> None:
        """Final flush, in data order: ingest (drain, durable, acks) → hand-off → pipeline (open
        passes) → publisher (wait for the aggregator's confirmations)."""
        if self.ingest is not None:
            self.ingest.stop()
        if self.handoff is not None:
            self.handoff.close()
        if self.stage is not None:
            self.stage.flush()
        if self.publisher is not None and not self.publisher.wait_confirmed(self.cfg.pipeline.final_confirm_s):
            log.warning("%d pass batches not confirmed by the aggregator at shutdown; the restarted worker "
                        "re-sends them from its archive replay", self.publisher.unconfirmed)
