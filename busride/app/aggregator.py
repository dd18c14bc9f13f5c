"""The aggregator: workers' pass batches in; the one segment store of a scaled-out deployment out.
SQLite only: a PostgreSQL store needs no aggregator (the workers write it; config refuses one).

Zenoh's callback only enqueues; one thread owns the store: check the batch (`passbatch.receive_batch`),
upsert its passes, recompute the touched segments' aggregates from *all* their stored passes
(order-free, so the result cannot depend on which worker sent what first), then confirm the batch.
A batch that fails anywhere is counted, logged and never confirmed (its worker re-sends it).

Fleet cross-calibration online (``[aggregator] fleet_gains_s``, docs/calibration.md): every that many
seconds (wall clock, checked between batches on the same thread, so it never races a batch) the
aggregator runs `calibrate_fleet` on its store — per-bus gains, drift alarms (logged at WARNING), the
per-bus table — and recomputes every segment with the new gains. Later batches' segments use the
table in force. 0 turns it off (`busride calibrate fleet --store DB` runs the same on demand).
``[aggregator] fleet_survey`` (a profiler survey, read at start) anchors each group of buses that
drives surveyed segments to the survey instead of its median bus (`busride calibrate fleet --survey`).
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import threading
import time
from typing import Any, Mapping

from busride import wire
from busride.app.pass_checks import check_batch
from busride.app.passbatch import PassBatch, confirm, receive_batch
from busride.core.csvinput import DEFAULT_SURVEY_SE

log = logging.getLogger(__name__)


class Aggregator:
    def __init__(self, session: Any, store: Any, min_passes: int = 3, known_workers: tuple[str, ...] = (),
                 segment_ids: set[str] | None = None, *, calibration: Mapping[str, Any] | None = None,
                 fleet_gains_s: float = 0.0, fleet_bootstrap: int = 200,
                 fleet_survey: Mapping[str, float] | None = None, fleet_survey_se: float = DEFAULT_SURVEY_SE) -> None:
        from busride.pipeline.passes.aggregate import Summarizer
        from busride.pipeline.passes.fleet import GainsWatch, gains_from_store

        self.session = session
        self.store = store
        self.min_passes = min_passes
        # one summarizer (segment lengths, the calibration's b1 SE, the per-bus gains in the store)
        self.summarizer = Summarizer(min_passes, {s.segment_id: s.length_m for s in store.segments()},
                                     calibration=calibration, gains=gains_from_store(store))
        self._gains_watch = GainsWatch(store, self.summarizer)  # `busride calibrate fleet` run beside us
        self.fleet_gains_s, self.fleet_bootstrap = float(fleet_gains_s), int(fleet_bootstrap)
        self.fleet_survey, self.fleet_survey_se = dict(fleet_survey or {}), float(fleet_survey_se)
        self._next_fleet = time.monotonic() + self.fleet_gains_s
        self.fleet: dict[str, Any] = {"runs": 0, "drift_alarms": sorted(b.bus_id for b in store.buses() if b.drift_alarm)}
        # defence in depth behind the router's ACL (busride/app/pass_checks.py): who may send, what may be stored
        self.known_workers, self.segment_ids = tuple(known_workers), segment_ids
        self.counters = {"batches": 0, "passes": 0, "bad_batches": 0, "segments_updated": 0, "rejected_passes": 0}
        self.workers: dict[str, int] = {}
        self._q: "queue.Queue[tuple[str, bytes]]" = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="aggregator", daemon=True)
        self._thread.start()
        self._sub = session.declare_subscriber(wire.passes_expr(), self._on_sample)

    @property
    def queued(self) -> int:
        return self._q.qsize()

    def _on_sample(self, sample: Any) -> None:
        self._q.put((str(sample.key_expr), sample.payload.to_bytes()))

    def _run(self) -> None:
        while not (self._stop.is_set() and self._q.empty()):
            self._maybe_calibrate_fleet()
            try:
                key, payload = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                self.handle(key, payload)
            except Exception as exc:  # keep serving; a bad batch is never confirmed
                self.counters["bad_batches"] += 1
                log.warning("pass batch on %s rejected: %s", key, exc)

    def handle(self, key: str, payload: bytes) -> PassBatch:
        """One received sample: check, store, confirm (the aggregator thread; raises on a bad batch)."""
        batch = receive_batch(key, payload)
        checked = check_batch(key, batch.worker, list(batch.passes), known_workers=self.known_workers,
                              segment_ids=self.segment_ids)  # raises BatchRefused: not stored, not confirmed
        for r, why in checked.rejected[:3]:
            log.warning("pass of %s on %s from %s dropped: %s", r.bus_id, r.segment_id, batch.worker, why)
        self.counters["rejected_passes"] += len(checked.rejected)
        batch = dataclasses.replace(batch, passes=tuple(checked.accepted))
        self.store_batch(batch)
        confirm(self.session, batch)
        return batch

    def _maybe_calibrate_fleet(self) -> None:
        if self.fleet_gains_s <= 0 or time.monotonic() < self._next_fleet:
            return
        self._next_fleet = time.monotonic() + self.fleet_gains_s
        try:
            self.calibrate_fleet()
        except Exception:  # keep aggregating; the next cadence tries again
            log.exception("fleet cross-calibration failed")

    def calibrate_fleet(self) -> Any:
        """Per-bus gains, drift alarms, the per-bus table; every segment recomputed (aggregator thread)."""
        from busride.pipeline.passes.fleet import calibrate_fleet

        t0 = time.monotonic()
        report = calibrate_fleet(self.store, self.summarizer, bootstrap=self.fleet_bootstrap,
                                 reference=self.fleet_survey or None, reference_rel_se=self.fleet_survey_se)
        self._gains_watch.refresh(force=True)   # our own table: the watch's stamp follows it
        self.fleet = {"runs": self.fleet["runs"] + 1, "drift_alarms": list(report.alarms), "buses": len(report.buses),
                      "segments_recomputed": report.segments_recomputed, "seconds": round(time.monotonic() - t0, 3),
                      "anchored_to_survey": sum(how == "reference" for how in report.anchored_by.values())}
        log.info("fleet cross-calibration: %d buses, drift alarms: %s, %d segments recomputed in %.1f s",
                 len(report.buses), ", ".join(report.alarms) or "none", report.segments_recomputed, self.fleet["seconds"])
        return report

    def store_batch(self, batch: PassBatch) -> None:
        from busride.storage.segments import AggregateRecord

        self._gains_watch.refresh()
        touched = self.store.upsert_passes(batch.passes)
        aggs = []
        for sid in sorted(touched):
            aggs.append(AggregateRecord(sid, self.summarizer(sid, self.store.passes(sid))))
        self.store.upsert_aggregates(aggs)
        self.counters["batches"] += 1
        self.counters["passes"] += len(batch.passes)
        self.counters["segments_updated"] += len(aggs)
        self.workers[batch.worker] = self.workers.get(batch.worker, 0) + len(batch.passes)

    def close(self) -> None:
        """Unsubscribe, then store what is queued (drained before the thread ends)."""
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self._stop.set()
        self._thread.join()
