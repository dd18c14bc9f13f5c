"""IngestService: Zenoh samples in; validated, deduped, archived, confirmed, handed on in order.

Threads: Zenoh's callback only copies the bytes and enqueues (bounded queue, ≤ 2 ms wait); one
worker thread owns everything else — validation, dedupe state, the ArchiveWriter, acks, the
pipeline hand-off — so none of it needs locks and the per-stream order is the worker's order.

Back-pressure: when the queue stays full the sample is *not* accepted (counted as
``queue_full``). That is safe because nothing unconfirmed is ever deleted by the edge: the sample
stays in the bus's spool and is re-sent after the ack timeout. Blocking Zenoh's thread instead
would stall every other subscriber of the session (and the routers' queues behind it).

Confirmation: every ``flush_interval_s`` the worker calls ``archive.flush_durable()``, then saves
the dedupe state, then publishes one ``busride.v1.Ack`` per bus with the seq ranges that became
durable (plus duplicates it saw again: their ack must have been lost). An ack therefore never
names a seq that a crash could take away.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter, defaultdict
from typing import Any, Callable, Collection, Sequence

from busride import wire
from busride.wire.header import pack_header
from busride.wire.records import GapEvent, Record
from busride.ingest.limits import KEEP_BYTES, clip
from busride.ingest.quarantine import QuarantineKeeper
from busride.ingest.seqset import SeqSet
from busride.ingest.state import IngestState, StreamState
from busride.ingest.streams import IDENTITY_REASONS, SEQ_WINDOW, hex16, implausible, payload_hash
from busride.ingest.validate import Limits, Rejected, check, remember
from busride.storage.archive import ArchiveWriter

log = logging.getLogger(__name__)

#: Rejections that are never confirmed besides the wire's: a bug, and the identity checks (time
#: order is identity — which of two disagreeing messages is wrong is not provable from one of them).
UNCONFIRMED_VALUE_REASONS = ("internal_error", "time_not_monotonic", *IDENTITY_REASONS)

#: Streams handed to the pipeline (status is ingest's own business: gaps, spool fill).
DELIVERED_STREAMS = ("accel", "gps")

__all__ = ["DELIVERED_STREAMS", "GapEvent", "IngestService", "attachment_for", "topic_for"]


_ACK_SUFFIX = "/" + wire.ACK_STREAM


_TOPICS: dict[tuple[str, str, str], str] = {}  # per stream, built once (checked key chunks + a string join)


def topic_for(fleet: str, bus: str, stream: str) -> str:
    """MCAP topic of a stream: the Zenoh key with a leading slash (Foxglove's topic convention)."""
    k = (fleet, bus, stream)
    t = _TOPICS.get(k)
    if t is None:
        if len(_TOPICS) >= 1 << 17:
            _TOPICS.clear()
        t = _TOPICS[k] = "/" + wire.key(fleet, bus, stream)
    return t


def attachment_for(d: wire.Decoded) -> bytes:
    """The attachment header as the edge sent it (resend flag aside), rebuilt for replay."""
    return pack_header(d.stream, d.seq, d.t_ns, minor=d.minor, epoch=d.epoch)


def _header(attachment: bytes | None) -> "wire.Header | None":
    try:
        return None if attachment is None else wire.unpack_header(attachment)
    except wire.HeaderError:
        return None


class _LogLimiter:
    """One log line per reason at most every ``period_s``, saying how many were suppressed."""

    def __init__(self, period_s: float = 5.0) -> None:
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._suppressed: Counter[str] = Counter()

    def warn(self, reason: str, msg: str) -> None:
        now = time.monotonic()
        if now - self._last.get(reason, -1e9) >= self.period_s:
            extra = f" (+{self._suppressed[reason]} more '{reason}' since last report)" if self._suppressed[reason] else ""
            log.warning("quarantined %s%s", msg, extra)
            self._last[reason] = now
            self._suppressed[reason] = 0
        else:
            self._suppressed[reason] += 1


class IngestService:
    """Ingest of the key expressions ``key_exprs`` (one string or several; None = every fleet's
    accel, gps and status streams, `busride.wire.data_exprs`): one subscriber per expression, so a
    shard that is a list of expressions (``busride/v1/sg/$*0/**``, ``…/$*5/**``) is one service.

    ``on_message(record)`` receives each delivered accel/gps message as a typed
    `busride.wire.AccelChunk` / `GpsFix` (with its seq), in order per stream; ``on_gap(GapEvent)``
    what will never arrive."""

    def __init__(
        self,
        session: Any,
        key_exprs: str | Sequence[str] | None,
        archive: ArchiveWriter,
        *,
        on_message: Callable[[Record], None] | None = None,
        on_gap: Callable[[GapEvent], None] | None = None,
        state_dir: str | None = None,
        clock: Callable[[], int] = time.time_ns,
        limits: Limits = Limits(),
        flush_interval_s: float = 0.5,
        gap_timeout_s: float = 60.0,
        start_hold_s: float = 2.0,
        max_buffer: int = 4096,
        queue_size: int = 20_000,
        advanced: bool = True,
        ingest_id: str = "ingest",
        state_save_s: float | None = None,
        roster: Collection[str] | None = None,
        quarantine: QuarantineKeeper | None = None,
    ) -> None:
        self.session = session
        if key_exprs is None:
            key_exprs = wire.data_exprs()
        self.key_exprs: tuple[str, ...] = (key_exprs,) if isinstance(key_exprs, str) else tuple(key_exprs)
        if not self.key_exprs:
            raise ValueError("IngestService needs at least one key expression")
        self.archive = archive
        self.on_message = on_message
        self.on_gap = on_gap
        self.clock = clock
        self.limits = limits
        self.flush_interval_s = flush_interval_s
        self.gap_timeout_ns = int(gap_timeout_s * 1e9)
        self.start_hold_ns = int(start_hold_s * 1e9)
        self.max_buffer = max_buffer
        self.advanced = advanced
        self.ingest_id = ingest_id
        # Each save appends a journal line per stream touched since the last one (IngestState.save):
        # with a moving fleet that is every stream, twice a second (≈ 7 % of ingest's worker at 700
        # buses). The state may lag the archive safely (start-up re-scans the archive from the file
        # open at the last save), so a large fleet can save it less often than it flushes.
        # None = after every durable flush (the default).
        self.state_save_ns = None if state_save_s is None else int(state_save_s * 1e9)
        self._last_state_save = -(1 << 62)
        self.counters: Counter[str] = Counter()
        self.quarantined: Counter[str] = Counter()
        self.gap_events: list[GapEvent] = []
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._queue_full = 0  # incremented on Zenoh's thread
        self._acks_ignored = 0  # likewise
        # Acks are put by their own thread: a BLOCKing put on the worker stalled it whenever the
        # router was busy pushing data back at us (bench/bench_fleet.py: 0.9 ms per ack, the worker
        # idle, samples dropped on the full queue). Order is kept (one FIFO, one sender) and an ack
        # is still only queued after the durable flush that it confirms.
        self._ack_q: queue.Queue = queue.Queue()
        self._ack_thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._worker: threading.Thread | None = None
        self._subs: list[Any] = []
        self._pending: dict[tuple[str, str, int], dict[str, SeqSet]] = defaultdict(dict)  # (fleet, bus, epoch)
        self._last_flush = time.monotonic()
        self._last_tick = time.monotonic()
        self._logq = _LogLimiter()
        # roster: the bus ids this fleet has (None = any). Others get no stream state, acks or gaps:
        # they are quarantined 'unknown_bus' under one rate limit for all of them (docs/ingest.md).
        self.roster: frozenset[str] | None = None if roster is None else frozenset(roster)
        self.keeper = quarantine or QuarantineKeeper(archive)
        self.state = IngestState(state_dir or (archive.directory / ".ingest-state"))
        for rep in archive.recovered:
            self.counters["files_recovered"] += 1
            self.counters["messages_recovered"] += rep.messages
        stats = self.state.load(archive.directory)
        log.info("ingest state: %d streams from %s, %d archive files re-read (%d seqs added)", stats["streams"],
                 self.state.path if stats["state_file"] else "no state file", stats["files_rescanned"], stats["messages_rescanned"])
        self.counters["state_messages_rescanned"] = stats["messages_rescanned"]
        self._epochs: dict[tuple[str, str, str], set[int]] = defaultdict(set)  # epochs seen per (fleet, bus, stream)
        self._epoch_log: dict[tuple[str, str, str], tuple[float, int]] = {}  # last new-epoch WARNING, how many since
        for f, b, s_, e in self.state.streams:
            self._epochs[(f, b, s_)].add(e)

    # -- lifecycle -------------------------------------------------------------------------------

    def start(self) -> "IngestService":
        """Start the worker, then subscribe (so nothing arrives before someone drains the queue)."""
        self._worker = threading.Thread(target=self._run, name="ingest-worker", daemon=True)
        self._worker.start()
        if self.session is not None:
            self._ack_thread = threading.Thread(target=self._ack_sender, name="ingest-acks", daemon=True)
            self._ack_thread.start()
            for ke in self.key_exprs:
                self._subscribe(ke)
        return self

    def _subscribe(self, key_expr: str) -> None:
        if self.advanced:
            try:
                import zenoh.ext as zext

                sub = zext.declare_advanced_subscriber(
                    self.session, key_expr, self._on_sample,
                    history=zext.HistoryConfig(detect_late_publishers=True),
                    recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
                    subscriber_detection=True,
                )
                self._subs.append(sub)
                try:
                    self._subs.append(sub.sample_miss_listener(self._on_miss))
                except Exception as exc:  # optional nicety
                    log.debug("no sample miss listener: %s", exc)
                return
            except Exception as exc:
                log.warning("advanced subscriber unavailable (%s); using a plain subscriber", exc)
        self._subs.append(self.session.declare_subscriber(key_expr, self._on_sample))

    def stop(self, close_archive: bool = True) -> None:
        """Unsubscribe, drain the queue, final durable flush + acks, close the archive (summary)."""
        for s in reversed(self._subs):
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs.clear()
        self._stop.set()
        if self._worker is not None:
            self._worker.join()
            self._worker = None
        else:
            self._drain_queue()
            self._start_held()
            self.keeper.flush(self.clock(), force=True)
            self._flush()
        if self._ack_thread is not None:  # the final acks are queued: send them, then stop the sender
            self._ack_q.put(None)
            self._ack_thread.join(30.0)
            self._ack_thread = None
        if close_archive:
            self.archive.close()
            self.state.save(self._archive_mark())
            self.state.close()

    def __enter__(self) -> "IngestService":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stats(self) -> dict[str, Any]:
        c = dict(self.counters)
        c["queue_full"] = self._queue_full
        c["ignored_acks"] = c.get("ignored_acks", 0) + self._acks_ignored
        c["queued"] = self._queue.qsize()
        c["quarantine_kept"] = self.keeper.kept  # records of their own; the rest summed per reason (rate limit)
        c["quarantine_summarised"] = self.keeper.summarised
        return {"counters": c, "quarantined": dict(self.quarantined), "gaps": len(self.gap_events),
                "streams": len(self.state.streams)}

    # -- Zenoh thread ----------------------------------------------------------------------------

    def _on_sample(self, sample: Any) -> None:
        """Zenoh callback: copy out the bytes, enqueue, return. Never raises, never blocks long."""
        try:
            key = str(sample.key_expr)
            if key.endswith(_ACK_SUFFIX):
                # our own confirmations (and other shards') match the fleet expression too. Drop them
                # here, not in the worker: an ack we put is delivered to this callback *inside our own
                # put()* on the worker thread, and queueing it there made the worker wait on its own
                # full queue (2 ms per ack) — the fleet-size ceiling in bench/bench_fleet.py.
                self._acks_ignored += 1
                return
            att = sample.attachment
            # the raw length, before anything is decoded: an oversized payload is reduced to its head
            # here, so the queue and the worker never hold it (busride.ingest.limits)
            item = (key, clip(sample.payload.to_bytes(), self.limits.max_payload_bytes),
                    None if att is None else clip(att.to_bytes(), KEEP_BYTES), self.clock())
        except Exception:
            self.counters["sample_copy_errors"] += 1
            return
        try:
            self._queue.put(item, timeout=0.002)
        except queue.Full:
            self._queue_full += 1

    def _on_miss(self, miss: Any) -> None:
        try:
            self.counters["zenoh_missed"] += int(miss.nb)
        except Exception:
            pass

    def feed(self, key: str, payload: bytes, attachment: bytes | None, receive_ns: int | None = None) -> bool:
        """Enqueue one sample as if Zenoh had delivered it (tests, replays); False when the queue is full."""
        try:
            self._queue.put_nowait((key, clip(bytes(payload), self.limits.max_payload_bytes),
                                    None if attachment is None else clip(bytes(attachment), KEEP_BYTES),
                                    self.clock() if receive_ns is None else receive_ns))
            return True
        except queue.Full:
            self._queue_full += 1
            return False

    # -- worker ----------------------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                item = self._queue.get(timeout=0.05)
            except queue.Empty:
                item = None
            if item is not None:
                self.handle(*item)
                for _ in range(2000):  # drain a batch before looking at the clocks again
                    try:
                        self.handle(*self._queue.get_nowait())
                    except queue.Empty:
                        break
            try:
                self._periodic()
            except Exception:  # e.g. disk full on fsync: nothing is acked, the edges keep their data
                self.counters["worker_errors"] += 1
                log.exception("durable flush / periodic work failed; retrying (nothing was confirmed)")
                self._stop.wait(0.5)
        self._drain_queue()
        self._start_held()
        self.keeper.flush(self.clock(), force=True)
        self._flush()

    def _drain_queue(self) -> None:
        while True:
            try:
                self.handle(*self._queue.get_nowait())
            except queue.Empty:
                return

    def _periodic(self) -> None:
        now = time.monotonic()
        if now - self._last_tick >= 0.2:
            self._last_tick = now
            self._tick()
        if now - self._last_flush >= self.flush_interval_s:
            self._last_flush = now
            self.keeper.flush(self.clock())
            self._flush()

    def handle(self, key: str, payload: bytes, attachment: bytes | None, receive_ns: int) -> str:
        """Process one sample (worker thread). Returns what happened: accepted/duplicate/late/quarantined/ignored."""
        try:
            return self._handle(key, payload, attachment, receive_ns)
        except Exception as exc:  # never crash on input: keep the bytes, count, log
            log.exception("internal error on %s", key)
            try:
                self._quarantine(key, payload, attachment, receive_ns, Rejected("internal_error", f"{type(exc).__name__}: {exc}"))
            except Exception:
                self.counters["internal_error_unarchived"] += 1
            return "quarantined"

    def _handle(self, key: str, payload: bytes, attachment: bytes | None, receive_ns: int) -> str:
        self.counters["received"] += 1
        if key.endswith("/" + wire.ACK_STREAM):
            self.counters["ignored_acks"] += 1  # our own confirmations (and other shards')
            return "ignored"
        hist = None
        st: StreamState | None = None
        hdr = _header(attachment)
        try:
            fleet, bus, stream = wire.parse_key(key)
            if self.roster is not None and bus not in self.roster:
                self._quarantine(key, payload, attachment, receive_ns,
                                 Rejected("unknown_bus", f"bus {bus!r} is not in the roster"), rate_key=f"unknown_bus/{fleet}")
                return "quarantined"  # no stream state, no ack, no gap: nothing per made-up id
            st = self.state.streams.get((fleet, bus, stream, hdr.epoch if hdr is not None else 0))
        except ValueError:
            pass
        if st is not None and hdr is not None and hdr.stream == st.stream and hdr.seq >= 1:
            # identity first, from the header (decode then checks it agrees with the payload)
            why = self._implausible(st, hdr.seq, hdr.t_ns)
            if why is not None:
                self._quarantine(key, payload, attachment, receive_ns, Rejected(why[0], f"{key}: {why[1]}"))
                return "quarantined"
            # validation's history is the highest seq accepted: only meaningful near it (a lone
            # message far away must not rule out the stream's real traffic, docs/ingest.md)
            hist = st.history if abs(hdr.seq - st.history.last_seq) <= SEQ_WINDOW else None
        elif st is not None:
            hist = st.history
        try:
            d = check(key, payload, attachment, receive_ns, self.limits, hist, hdr)
        except Rejected as rej:
            self._rejected(key, payload, attachment, receive_ns, rej, st, hdr)
            return "quarantined"
        if st is None or attachment is None:
            st = self._stream(d.fleet, d.bus, d.stream, d.epoch)
            why = self._implausible(st, d.seq, d.t_ns) if attachment is None else None
            if why is not None:
                self._quarantine(key, payload, attachment, receive_ns, Rejected(why[0], f"{key}: {why[1]}"))
                return "quarantined"
        h = payload_hash(d.payload)
        if d.seq in st.seen:
            old = st.recent.hash_of(d.seq)
            if old is not None and old != h:  # same identity, other content: never silently dropped
                self._quarantine(key, payload, attachment, receive_ns, Rejected(
                    "conflict", f"{key} seq {d.seq}: archived payload sha256 {hex16(old)}, this one {hex16(h)}"))
                return "quarantined"
            self.counters["duplicate"] += 1
            self._pending[(d.fleet, d.bus, d.epoch)].setdefault(d.stream, SeqSet()).add(d.seq)  # our ack was lost or late: confirm again
            return "duplicate"
        pends = self._pending[(d.fleet, d.bus, d.epoch)]
        pend = pends.get(d.stream)
        if pend is None:   # (not setdefault: that would build a SeqSet per message)
            pend = pends[d.stream] = SeqSet()
        schema_name, schema_enc, schema_data = wire.schema_for(d.stream)
        meta = {"fleet": d.fleet, "bus": d.bus, "stream": d.stream, "wire": "v1"}
        if d.epoch:
            meta["epoch"] = f"{d.epoch:016x}"
        self.archive.write(topic_for(d.fleet, d.bus, d.stream), schema_name, schema_enc, schema_data, "protobuf", d.payload,
                           d.seq, d.t_ns, receive_ns, meta)
        st.seen.add(d.seq)
        st.recent.add(d.seq, d.t_ns, h)
        self.state.touch(st)
        pend.add(d.seq)
        remember(st.history, d)
        self.counters[f"archived_{d.stream}"] += 1
        if d.resend:
            self.counters["resent_accepted"] += 1
        if d.stream == "status":
            self._edge_gaps(d, receive_ns)
            return "accepted"
        return self._order(st, d, receive_ns)

    # -- stream identity (docs/ingest.md "Stream identity") ----------------------------------------

    def _stream(self, fleet: str, bus: str, stream: str, epoch: int) -> StreamState:
        """The state of (fleet, bus, stream, epoch), created on first use; a new epoch of a known
        stream is a new sequence (a replaced spool), said once at WARNING."""
        k = (fleet, bus, stream, epoch)
        st = self.state.streams.get(k)
        if st is None:
            st = self.state.get(*k)
            others = self._epochs[(fleet, bus, stream)]
            if others and stream in DELIVERED_STREAMS:  # (status: latest wins, its numbering is no sequence)
                self.counters["new_epochs"] += 1
                # once per epoch; a flood of made-up epochs on one stream: one line a minute, counted
                last, quiet = self._epoch_log.get((fleet, bus, stream), (-1e9, 0))
                if time.monotonic() - last >= 60.0:
                    log.warning("bus %s stream %s: new spool epoch %016x, sequence restarts (earlier epochs: %s)%s", bus, stream, epoch,
                                ", ".join(f"{e:016x}" for e in sorted(others)[:4]) + (" ..." if len(others) > 4 else ""),
                                f" (+{quiet} more new epochs of this stream since the last report)" if quiet else "")
                    self._epoch_log[(fleet, bus, stream)] = (time.monotonic(), 0)
                else:
                    self._epoch_log[(fleet, bus, stream)] = (last, quiet + 1)
            others.add(epoch)
        return st

    def _implausible(self, st: StreamState, seq: int, t_ns: int) -> tuple[str, str] | None:
        if seq in st.seen:
            return None  # a duplicate (or a conflict): judged by its payload hash
        return implausible(st.recent, st.seen.max, seq, t_ns, check_time=st.stream != "status")

    def _start(self, st: StreamState, first: int, now_ns: int) -> None:
        """Start live order at ``first``; if that is above 1, seqs 1..first-1 become a gap unless
        they arrive within gap_timeout_s (an edge re-sends what it still has within seconds)."""
        st.next = first
        self.state.touch(st)
        if first > 1 and st.stream in wire.DATA_STREAMS and st.seen.union(st.gaps).missing_within(1, first - 1):
            st.start_pending = (first, now_ns)

    def _start_gap(self, st: StreamState, now_ns: int) -> None:
        assert st.start_pending is not None
        first, _ = st.start_pending
        st.start_pending = None
        t_after = st.recent.time_of(first) or 0
        for a, b in st.seen.union(st.gaps).missing_within(1, first - 1):
            self._record_gap(st, a, b, "before_first", now_ns, 0, t_after)

    # -- ordering and gaps -----------------------------------------------------------------------

    def _order(self, st: StreamState, d: wire.Decoded, now_ns: int) -> str:
        if st.next is None and self.start_hold_ns <= 0:
            self._start(st, d.seq, now_ns)
        if st.next is None:
            # A stream this ingest has never seen: where does it start? Its first arrival need not
            # be its lowest seq (a spool drain, late-joiner history replies after live samples),
            # so hold arrivals for start_hold_s and start at the lowest one.
            st.buffer[d.seq] = d
            if st.hole_since_ns is None:
                st.hole_since_ns = now_ns
            return "accepted"
        if d.seq == st.next:
            self._deliver(st, d)
            self._drain(st, now_ns)
            return "accepted"
        if d.seq > st.next:
            st.buffer[d.seq] = d
            if st.hole_since_ns is None:
                st.hole_since_ns = now_ns
            self.counters["reordered_held"] += 1
            if len(st.buffer) > self.max_buffer:
                self._declare_gap(st, now_ns, "buffer_full")
            return "accepted"
        # below next: its place in the live order has passed (declared a gap, or before this
        # stream's first message). Archived (replay has it), counted, not handed on out of order.
        self.counters["late_after_gap" if d.seq in st.gaps else "late"] += 1
        log.info("late %s seq %d (next is %d): archived, not delivered live", d.key, d.seq, st.next)
        return "late"

    def _deliver(self, st: StreamState, d: wire.Decoded) -> None:
        st.next = d.seq + 1
        self.state.touch(st)
        st.last_delivered_t_ns = d.t_ns
        if self.on_message is None or d.stream not in DELIVERED_STREAMS:
            return
        try:
            self.on_message(d.record)  # the typed record, built once (validation read the same array)
        except Exception:
            self.counters["on_message_errors"] += 1
            log.exception("on_message failed on %s seq %d", d.key, d.seq)

    def _drain(self, st: StreamState, now_ns: int) -> None:
        while True:
            st.advance_over_known()
            d = st.buffer.pop(st.next, None)
            if d is None:
                break
            self._deliver(st, d)
        st.hole_since_ns = now_ns if st.buffer else None

    def _declare_gap(self, st: StreamState, now_ns: int, reason: str) -> None:
        """Give up on the hole at ``next``: record it, hand on what waits behind it."""
        if not st.buffer or st.next is None:
            return
        first_after = min(st.buffer)
        t_after = st.buffer[first_after].t_ns
        for a, b in st.seen.union(st.gaps).missing_within(st.next, first_after - 1):
            self._record_gap(st, a, b, reason, now_ns, st.last_delivered_t_ns, t_after)
        st.next = first_after
        self._drain(st, now_ns)

    def _record_gap(self, st: StreamState, a: int, b: int, reason: str, now_ns: int, t_before: int, t_after: int) -> None:
        ev = GapEvent(st.fleet, st.bus, st.stream, a, b, reason, now_ns, t_before, t_after)
        self.archive.write_gap(st.fleet, st.bus, st.stream, a, b, reason, now_ns, t_before, t_after, epoch=st.epoch)
        st.gaps.add_range(a, b)
        self.state.touch(st)
        self.gap_events.append(ev)
        self.counters["gaps"] += 1
        self.counters["gap_seqs"] += b - a + 1
        self._pending[(st.fleet, st.bus, st.epoch)].setdefault(st.stream, SeqSet())
        # a quarantined message already had its (rate-limited) warning: its gap is a detail
        log.log(logging.INFO if reason == "quarantined" else logging.WARNING,
                "gap %s seq %d..%d (%d missing, %s)", st.id, a, b, b - a + 1, reason)
        if self.on_gap is not None:
            try:
                self.on_gap(ev)
            except Exception:
                self.counters["on_gap_errors"] += 1
                log.exception("on_gap failed")

    def _edge_gaps(self, d: wire.Decoded, now_ns: int) -> None:
        """The edge says it discarded seqs (spool full): record them once, stop waiting for them."""
        for g in d.message.gaps:
            st = self._stream(d.fleet, d.bus, g.stream, d.epoch)  # the status's spool numbered them
            missing = st.seen.union(st.gaps).missing_within(g.first, g.last)
            for a, b in missing:
                self._record_gap(st, a, b, f"edge_{g.reason or 'reported'}", now_ns, g.t_first_ns, g.t_last_ns)
            self._pending[(d.fleet, d.bus, d.epoch)].setdefault(g.stream, SeqSet())
            if missing and st.next is not None:
                self._drain(st, now_ns)

    def _tick(self, force: bool = False) -> None:
        now = self.clock()
        for st in self.state.streams.values():
            if st.next is None:
                if st.buffer and (force or now - (st.hole_since_ns or now) >= self.start_hold_ns):
                    self._start(st, min(st.buffer), now)
                    self._drain(st, now)
                continue
            if st.start_pending is not None and (force or now - st.start_pending[1] >= self.gap_timeout_ns):
                self._start_gap(st, now)
            if st.buffer and st.hole_since_ns is not None and (force or now - st.hole_since_ns >= self.gap_timeout_ns):
                self._declare_gap(st, now, "timeout")
        self.archive.maybe_rotate()

    def _start_held(self) -> None:
        """Hand on what new streams hold (shutdown: nothing more will arrive before them)."""
        now = self.clock()
        for st in self.state.streams.values():
            if st.next is None and st.buffer:
                self._start(st, min(st.buffer), now)
                self._drain(st, now)

    def declare_open_gaps(self) -> None:
        """Give up on every open hole now (end of a replay or a shutdown that wants a final answer)."""
        self._tick(force=True)

    # -- quarantine ------------------------------------------------------------------------------

    def _quarantine(self, key: str, payload: bytes, attachment: bytes | None, receive_ns: int, rej: Rejected,
                    rate_key: str | None = None) -> None:
        # bounded: a few KiB of the payload, rate-limited per key, the rest summed (busride.ingest.quarantine)
        self.keeper.keep(key, rej.reason, rej.detail, payload, attachment, receive_ns, rate_key)
        self.quarantined[rej.reason] += 1
        self.counters["quarantined"] += 1
        self._logq.warn(rej.reason, f"{key!r} ({len(payload)} bytes): {rej.reason}: {rej.detail}")

    def _rejected(self, key: str, payload: bytes, attachment: bytes | None, receive_ns: int, rej: Rejected,
                  st: StreamState | None, hdr: "wire.Header | None") -> None:
        """Quarantine ``rej``; confirm it only when it is bad *content* of a plausible identity."""
        if rej.reason in wire.REASONS or rej.reason in UNCONFIRMED_VALUE_REASONS:
            self._quarantine(key, payload, attachment, receive_ns, rej)  # structure or identity: never confirmed
            return
        if st is not None and hdr is not None and hdr.seq in st.seen:
            old, new = st.recent.hash_of(hdr.seq), payload_hash(payload)
            if old is not None and old != new:
                self._quarantine(key, payload, attachment, receive_ns, Rejected(
                    "conflict", f"{key} seq {hdr.seq}: archived payload sha256 {hex16(old)}, this one {hex16(new)} ({rej.reason})"))
                return
        self._quarantine(key, payload, attachment, receive_ns, rej)
        self._settle_quarantined(key, attachment, receive_ns)

    def _settle_quarantined(self, key: str, attachment: bytes | None, receive_ns: int) -> None:
        """A message rejected for its *values* (NaN, clock window, GPS jump …) after its identity
        checked out (key, header and payload agree on bus, stream and seq): its bytes are now kept in
        the quarantine channel, so confirm it (else the edge re-sends it forever and it never leaves
        the spool) and record its seq as a gap at once (the pipeline must not wait for it, and must
        know it is missing). Structurally bad input (wire.REASONS) is never confirmed: a mangled copy
        must not make the edge drop the good one."""
        try:
            fleet, bus, stream = wire.parse_key(key)
            hdr = wire.unpack_header(attachment or b"")
        except Exception:
            return
        if hdr.stream != stream or stream not in wire.DATA_STREAMS or hdr.seq < 1:
            return
        st = self._stream(fleet, bus, stream, hdr.epoch)
        self._pending[(fleet, bus, hdr.epoch)].setdefault(stream, SeqSet()).add(hdr.seq)
        if hdr.seq in st.seen or hdr.seq in st.gaps:
            return
        self._record_gap(st, hdr.seq, hdr.seq, "quarantined", receive_ns, hdr.t_ns, hdr.t_ns)
        if st.next is not None:
            self._drain(st, receive_ns)

    # -- durability and acks ---------------------------------------------------------------------

    def _archive_mark(self) -> str | None:
        if self.archive.current_path is not None:
            return self.archive.current_path.name
        if self.archive.files:
            return self.archive.files[-1].name
        return self.state.archive_mark

    def flush(self) -> None:
        """Make everything so far durable and confirm it (worker thread, or after stop)."""
        self._flush()

    def _flush(self) -> None:
        if self.archive.written == self.archive.durable and not self._pending:
            return
        self.archive.flush_durable()
        mono = time.monotonic_ns()
        if self.state_save_ns is None or mono - self._last_state_save >= self.state_save_ns:
            self.state.save(self._archive_mark())
            self._last_state_save = mono
        self.counters["flushes"] += 1
        pending, self._pending = self._pending, defaultdict(dict)
        now = self.clock()
        for (fleet, bus, epoch), per_stream in pending.items():
            infos = {}
            for stream, seqs in per_stream.items():
                st = self.state.get(fleet, bus, stream, epoch)
                infos[stream] = wire.StreamAckInfo(tuple(seqs.ranges()), max(0, st.seen.union(st.gaps).prefix_end(1)))
            self._send_ack(fleet, bus, infos, now, epoch)

    def _send_ack(self, fleet: str, bus: str, infos: dict, now_ns: int, epoch: int = 0) -> None:
        """One ack per (bus, epoch): its header names the epoch, so the edge of another spool ignores it."""
        payload = wire.encode_ack(bus, infos, ingest_id=self.ingest_id, t_ns=now_ns)
        self.counters["acks_sent"] += 1
        if self.session is None:
            return
        if self._ack_thread is not None:
            self._ack_q.put((fleet, bus, payload, now_ns, epoch))
            return
        self._put_ack(fleet, bus, payload, now_ns, epoch)

    def _ack_sender(self) -> None:
        while True:
            item = self._ack_q.get()
            if item is None:
                return
            self._put_ack(*item)

    def _put_ack(self, fleet: str, bus: str, payload: bytes, now_ns: int, epoch: int = 0) -> None:
        import zenoh

        try:
            # BLOCK: an ack must not be dropped by a full queue (it is tiny; the link to our router
            # is ours alone). A lost ack still costs only a re-send + duplicate, never data.
            self.session.put(wire.ack_key(fleet, bus), payload, attachment=wire.ack_attachment(now_ns, epoch),
                             congestion_control=zenoh.CongestionControl.BLOCK)
        except Exception as exc:
            self.counters["ack_errors"] += 1
            log.warning("ack to %s/%s failed: %s", fleet, bus, exc)
