"""The ingest → pipeline hand-off, batched.

Ingest delivers validated messages one at a time (in order per stream) as typed records
(`busride.wire.AccelChunk` / `GpsFix`). Handing them on one by one costs a Python call chain per 0.2 s block per bus; collecting them for up to ``period_s`` and
calling `PipelineStage.on_messages(batch)` filters all buses' blocks in one W_k call and pushes all
GPS fixes to the matcher at once — about 2.4× the throughput per core (docs/performance.md) and,
because the stage works in event time, the same passes (tests/app/test_demo.py compares a live run with a
replay of its archive, which batches 2 000 records at a time; tests/app/test_reprocess.py the stage fed
one by one and in batches of 700–5 000).

A gap flushes what is buffered first, so the pipeline sees data and gaps in arrival order.

Two locks: ``_lock`` guards the buffer only; ``_stage_lock`` serialises the calls into the stage.
A flush swaps the buffer and takes the stage lock *before* letting go of the buffer lock (so
batches and gaps reach the stage in the order they were cut), then runs the stage with only the
stage lock held: ingest's worker keeps decoding and archiving (appending to the new buffer) while
a batch is in the pipeline — the GIL is released in sosfilt, SQLite and fsync, so on two cores
they overlap — instead of waiting on the buffer lock for the whole batch (cProfile of the
benchmark's earlier single-lock hand-off: 37 % of ingest's worker thread in that wait).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable, Protocol

from busride.wire.records import GapEvent, Record

log = logging.getLogger(__name__)

#: The gaps that matter to the pipeline (a status gap is ingest's own business).
PIPELINE_STREAMS = ("accel", "gps")


class Stage(Protocol):
    """What the hand-off feeds: `busride.pipeline.passes.PipelineStage` (or a wrapper of it)."""

    def on_messages(self, batch: list[Record]) -> None: ...

    def on_gap(self, bus: str) -> None: ...


class BatchedHandoff:
    """``on_message`` / ``on_gap`` for `IngestService`; hands batches to ``stage`` on its own timer."""

    def __init__(self, stage: Stage, period_s: float = 0.1, max_n: int = 5000) -> None:
        self.stage = stage
        self.period_s = float(period_s)
        self.max_n = int(max_n)
        self.errors = 0
        self._buf: list[Record] = []
        self._oldest = 0.0
        self._lock = threading.Lock()        # the buffer
        self._stage_lock = threading.Lock()  # calls into the stage, one at a time, in cut order
        self._stop = threading.Event()
        self._timer = threading.Thread(target=self._tick, name="pipeline-handoff", daemon=True)
        self._timer.start()

    def on_message(self, record: Record) -> None:
        self._lock.acquire()
        if not self._buf:
            self._oldest = time.monotonic()
        self._buf.append(record)
        if len(self._buf) >= self.max_n:
            self._hand_on()  # releases the buffer lock
        else:
            self._lock.release()

    def on_gap(self, gap: GapEvent) -> None:
        self._lock.acquire()
        self._hand_on(gap if gap.stream in PIPELINE_STREAMS else None)

    def flush(self) -> None:
        self._lock.acquire()
        self._hand_on()

    def close(self) -> None:
        """Stop the timer and hand on what is left (call before `PipelineStage.flush`)."""
        self._stop.set()
        self._timer.join(timeout=5)
        self.flush()

    def _tick(self) -> None:
        while not self._stop.wait(self.period_s / 2):
            self._lock.acquire()
            if self._buf and time.monotonic() - self._oldest >= self.period_s:
                self._hand_on()
            else:
                self._lock.release()

    def _hand_on(self, gap: GapEvent | None = None) -> None:
        """Called with the buffer lock held; releases it. Cuts the buffer, then hands the batch
        (and then ``gap``) to the stage under the stage lock only (see module doc)."""
        batch, self._buf = self._buf, []
        self._stage_lock.acquire()  # before the buffer lock is released: cut order = stage order
        self._lock.release()
        try:
            if batch:
                self._guard(self.stage.on_messages, batch)
            if gap is not None:
                self._guard(self.stage.on_gap, gap.bus)
        finally:
            self._stage_lock.release()

    def _guard(self, fn: Callable[[Any], None], arg: Any) -> None:
        # A pipeline bug must not kill ingest's worker or the timer: say what failed, keep going
        # (the archive still holds the data; `busride replay --pipeline` re-processes it).
        try:
            fn(arg)
        except Exception:
            self.errors += 1
            log.exception("pipeline failed on a batch of input (kept in the archive; re-process with `busride replay --pipeline`)")
