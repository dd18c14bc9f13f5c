"""Per-bus keyed state: W_k weighting, O(1) span integrals, and cutting the stream into passes.

State machine of one bus (event time throughout; arrival order does not matter):

    blocks ──► reorder buffer (keyed by t0_ns: an identical re-send lands on the same key)
                 │ release in t0 order when the block is *contiguous* with what was processed
                 │ (next seq, or t0 == processed_until; seq 1 = a stream's very first block),
                 │ or when the bus's watermark
                 │ (latest event time seen − lateness_s) has passed it, or on flush()/on_gap()
                 ▼
           W_k filter (state carried across blocks; RESET when the released block does not
                 │ follow on: seq gap, time discontinuity > 1.5 samples, NaN run, rate change,
                 │ explicit on_gap). Samples within settle_s after a reset are *settling*.
                 ▼
           chunk list: per block, the running totals Σ a_w²·dt, Σ a_w⁴·dt, valid seconds,
                 │ settling seconds at its start (continuing across blocks) and the W_k state at
                 │ its start. Any span [ta, tb] is P(tb) − P(ta): O(log chunks) lookup; inside the
                 │ chunk, P(t) re-weights its raw samples before t from that state. Trimmed behind
                 │ min(oldest pending crossing − LEAD_MAX_S, max(min(processed_until, newest GPS
                 │ fix) − retain_s, newest exit seen − ORDER_SLACK_S − LEAD_MAX_S)): the crossings
                 │ come from GPS, so data is kept while GPS lags (≤ 1 h); a bus's crossings come in
                 │ time order, so behind its newest exit only the next pass's lead-in is needed.
                 ▼
           crossings (from the matcher) wait until processed_until ≥ t_exit + the trailing margin
                 (≈ 20 m of travel, ≤ TRAIL_MAX_S), then become a Pass.

Every chunk also keeps its block's *raw* samples (gravity removed, not weighted) as int16 codes with
the block's offset and step (`quantise`: error ≤ range / 131068): the profile-reconstruction
estimator deconvolves them (`pipeline.science.estimators`). They live and die with the chunk (same
trimming), plus LEAD_MAX_S before the oldest pending crossing so a pass has its ≈ 30 m lead-in (a bus
that waited at a stop or a light just before the segment too). Memory per bus at 750 Hz: the raw
samples, 2 B each (1.5 kB/s), plus ≈ 0.5 kB per chunk; no per-sample prefix sums (they were 32 B per
sample: issue 13). A moving bus keeps ≈ 75–90 s (its newest exit is seconds old): ≈ 0.16 MB; a bus
without crossings keeps retain_s = 300 s: ≈ 0.62 MB (bench/bench_windowing_memory.py), more while
GPS lags (≤ MAX_GPS_WAIT_S). docs/map.md.

Blocks that arrive after their place was processed (later than lateness_s) are counted in
``stats["late_dropped"]`` and logged, never silently merged in a way that would change passes
already emitted. Re-sends of processed blocks are counted in ``stats["duplicates"]``.
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from scipy import signal

from busride.pipeline.passes._science import MIN_FS_HZ, PAPER_TABLE8, SETTLE_S, dc_len, lta_class, ride_quality_class, sos_and_zi
from busride.pipeline.passes.pass_ import FlagRules, Pass, order_flags
from busride.pipeline.science.estimators import (DEFAULT_ESTIMATOR, NAN_ESTIMATE, TRAIL_M, PassSignal, RatioEstimator,
                                                 ReconstructionEstimator, check_estimator)
from busride.storage.segments.model import time_key_ns

MAX_GPS_WAIT_S = 3600.0  # acceleration kept at most this long waiting for a lagging GPS stream
LEAD_MAX_S = 60.0        # raw samples kept before a pending crossing: 30 m of lead-in even after a stop
ORDER_SLACK_S = 5.0      # a bus's next crossing may enter this much before the newest exit seen (boundary timing)
TRAIL_MAX_S = 10.0       # a pass waits at most this long past its exit for its 20 m trailing record
# A pass waits for the GPS fix past its record's end in GPS time, not for so many seconds of
# acceleration: how much acceleration arrives before that fix depends on arrival order (a batch after
# a stall brings minutes of it first), and a pass built without the fix reads other positions — live
# and replay would differ. A bus whose GPS stops waits at most MAX_GPS_WAIT_S (or the flush, a gap).
# Fixes later than GPS_PLACE_S past the record's end never place it (a layover's GPS silence: the
# next fix, minutes later, would stretch the record's last positions; the speed is held instead).
GPS_PLACE_S = 30.0

log = logging.getLogger(__name__)
G = 9.80665


@dataclass
class _Block:
    t0_s: float
    rate_hz: float
    samples: np.ndarray
    seq: int | None
    gravity_included: bool

    @property
    def t_end_s(self) -> float:
        return self.t0_s + len(self.samples) / self.rate_hz


QMAX = 32767   # int16 codes −QMAX … QMAX (−32768 unused: symmetric about the chunk's mid-range)


def quantise(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows of raw samples (k × n, float) → int16 codes and per-row (offset, step), with
    x ≈ offset + step·code: offset is the row's mid-range, step its range / (2·QMAX), so the
    error is ≤ step / 2 (a uniform rounding error, RMS step / √12) whatever the row's level
    or spread. A constant row has step 0 and decodes exactly."""
    lo, hi = x.min(axis=1), x.max(axis=1)
    offset = 0.5 * (lo + hi)
    step = (hi - lo) / (2 * QMAX)
    inv = np.divide(1.0, step, out=np.zeros_like(step), where=step > 0)
    q = np.rint((x - offset[:, None]) * inv[:, None])
    return np.clip(q, -QMAX, QMAX).astype(np.int16), offset, step


class _Chunk:
    """One processed block: the running totals at its start, the W_k filter state at its start and
    its raw samples as int16 codes with the block's offset and step (`quantise`). Running totals
    inside it are recomputed on demand by re-filtering the decoded samples from that state (`at`),
    so no per-sample prefix sums are kept (issue 13)."""

    __slots__ = ("t0", "dt", "rate_hz", "state", "codes")

    def __init__(self, t0: float, dt: float, rate_hz: float, state: np.ndarray, codes: np.ndarray) -> None:
        self.t0 = t0
        self.dt = dt
        self.rate_hz = rate_hz
        # float64 [Σa_w²dt, Σa_w⁴dt, valid s, settling s at t0, settle_until_s, offset, step,
        #          W_k zi (sections × 2)]
        self.state = state
        self.codes = codes   # the block's raw samples, int16 (n): x = offset + step·code

    @property
    def size(self) -> int:
        return self.codes.size

    @property
    def raw(self) -> np.ndarray:
        """The block's raw samples, decoded (float64): the reconstruction's and `at`'s input."""
        return self.state[5] + self.state[6] * self.codes

    @property
    def t_end(self) -> float:
        return self.t0 + self.codes.size * self.dt

    def at(self, t: float) -> np.ndarray:
        """Running totals at event time t (linear between the sample edges t0 + k·dt, as a
        per-sample prefix sum would give): the totals at t0 plus the samples of this chunk before
        t, weighted again from the stored filter state. The int16 rounding of the input is the only
        difference to the original float64 pass (≈ 1e-6 relative; test_windowing)."""
        n = self.codes.size
        base = self.state[:4]
        f = min(max((t - self.t0) / self.dt, 0.0), float(n))
        if n == 0 or f <= 0.0:
            return base.copy()
        k = min(int(f), n - 1)
        w = f - k
        m = k + 1 if w > 0.0 else k        # samples needed: 0..k-1 whole, sample k by the fraction w
        sos, _ = sos_and_zi(self.rate_hz)
        zi = self.state[7:].reshape(sos.shape[0], 2)
        y = signal.sosfilt(sos, self.state[5] + self.state[6] * self.codes[:m], zi=zi)[0]
        if self.state[4] <= self.t0:
            # no sample of the chunk settling (the common case): the same sums, bit for bit,
            # without the masks and the stacked (4, m) array (≈ 55 → 43 µs; two per pass)
            y2 = y * y
            s2, s4, one = y2 * self.dt, y2 * y2 * self.dt, np.full(m, self.dt)
            out = base + np.array([s2[:k].sum(), s4[:k].sum(), one[:k].sum(), 0.0])
            if w > 0.0:
                out += w * np.array([s2[k], s4[k], one[k], 0.0])
            return out
        settling = (self.t0 + self.dt * np.arange(m)) < self.state[4]
        valid = ~settling
        y2 = y * y
        parts = np.stack((np.where(valid, y2 * self.dt, 0.0), np.where(valid, y2 * y2 * self.dt, 0.0),
                          valid * self.dt, settling * self.dt))
        out = base + parts[:, :k].sum(axis=1)
        if w > 0.0:
            out += w * parts[:, k]
        return out


@dataclass
class _BusState:
    bus_id: str
    buffer: dict[int, _Block] = field(default_factory=dict)
    watermark_s: float = -math.inf
    processed_until_s: float | None = None
    last_seq: int | None = None
    rate_hz: float | None = None
    zi: np.ndarray | None = None  # W_k section state of this bus, (n_sections, 2)
    reset_next: bool = True
    settle_until_s: float = -math.inf
    chunks: list[_Chunk] = field(default_factory=list)
    chunk_t0: list[float] = field(default_factory=list)
    chunk_end: list[float] = field(default_factory=list)
    totals: np.ndarray = field(default_factory=lambda: np.zeros(4))
    gps_t: list[np.ndarray] = field(default_factory=list)
    gps_v: list[np.ndarray] = field(default_factory=list)
    gps_h: list[np.ndarray] = field(default_factory=list)
    gps_lat: list[np.ndarray] = field(default_factory=list)
    gps_lon: list[np.ndarray] = field(default_factory=list)
    gps_clean: bool = False  # gps_* is one array, sorted and without duplicate times (`Windowing._gps`)
    crossings: list[Any] = field(default_factory=list)
    gps_until_s: float = -math.inf  # newest GPS fix seen: crossings can only come for times before it
    exits_until_s: float = -math.inf  # newest exit of a crossing seen: the next one enters after it

    def cum(self, t: float) -> np.ndarray:
        """Running totals (Σa²dt, Σa⁴dt, valid s, settling s) at event time t."""
        if not self.chunks:
            return np.zeros(4)
        i = bisect.bisect_right(self.chunk_t0, t) - 1
        if i < 0:
            return self.chunks[0].at(self.chunks[0].t0)
        return self.chunks[i].at(t)


class Windowing:
    """W_k-weighted seat acceleration per bus, cut by matcher crossings into `Pass` records.

    ``calibration_tables`` maps bus type → CalibrationTable (``"default"`` or PAPER_TABLE8 when a
    type is missing); ``bus_types`` maps bus id → bus type.
    """

    def __init__(
        self,
        calibration_tables: Mapping[str, Any] | None = None,
        bus_types: Mapping[str, str] | None = None,
        default_bus_type: str = "default",
        lateness_s: float = 30.0,
        retain_s: float = 300.0,
        rules: FlagRules = FlagRules(),
        estimator: str = DEFAULT_ESTIMATOR,
        noise_m_s2: float = 0.02,
        seat_ahead_m: float = 0.0,
        wheelbase_m: float = 0.0,
    ) -> None:
        self.estimator = check_estimator(estimator)
        # both estimators run on every pass (their results are stored side by side); ``estimator``
        # says which one fills the pass's iri_m_per_km / iri_sigma / lta_class
        self.reconstruction = ReconstructionEstimator(noise_m_s2=noise_m_s2, seat_ahead_m=seat_ahead_m,
                                                      wheelbase_m=wheelbase_m)
        self.tables = dict(calibration_tables or {})
        self.bus_types = dict(bus_types or {})
        self.default_bus_type = default_bus_type
        self.lateness_s = float(lateness_s)
        self.retain_s = float(retain_s)
        self.rules = rules
        self._buses: dict[str, _BusState] = {}
        self.stats = {"blocks": 0, "duplicates": 0, "late_dropped": 0, "rejected": 0, "resets": 0, "passes": 0,
                      "crossings_out_of_order": 0}

    # --- input ----------------------------------------------------------------------------
    def _bus(self, bus: str) -> _BusState:
        st = self._buses.get(bus)
        if st is None:
            st = self._buses[bus] = _BusState(bus)
        return st

    def add_accel(self, bus: str, t0_s: float, rate_hz: float, samples: np.ndarray, seq: int | None = None,
                  gravity_included: bool = False) -> None:
        """Buffer one block of vertical seat acceleration (m/s²) starting at event time t0_s."""
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"bus {bus}: accel block at t0={t0_s}: bad rate_hz {rate_hz!r}")
        x = np.asarray(samples, dtype=float).ravel()
        if x.size == 0:
            return
        st = self._bus(bus)
        key = int(round(t0_s * 1e9))
        if st.processed_until_s is not None and t0_s < st.processed_until_s - 0.5 / rate_hz:
            if key in st.buffer or self._was_processed(st, t0_s):
                self.stats["duplicates"] += 1
            else:
                self.stats["late_dropped"] += 1
                log.warning("bus %s: accel block t0=%.3f s arrived after its place was processed (later than "
                            "lateness %.0f s): not used", bus, t0_s, self.lateness_s)
            return
        if key in st.buffer:
            self.stats["duplicates"] += 1
            return
        st.buffer[key] = _Block(float(t0_s), float(rate_hz), x, seq, gravity_included)
        st.watermark_s = max(st.watermark_s, t0_s + x.size / rate_hz)
        self._release(st, final=False)

    @staticmethod
    def _was_processed(st: _BusState, t0_s: float) -> bool:
        """Does t0 fall inside a processed chunk (a re-send), rather than in a gap we skipped?"""
        i = bisect.bisect_right(st.chunk_t0, t0_s + 1e-9) - 1
        return i >= 0 and t0_s < st.chunks[i].t_end - 1e-9

    def add_gps(self, bus: str, t_s: Any, speed_mps: Any = None, hdop: Any = None, lat: Any = None, lon: Any = None) -> None:
        """Buffer GPS fixes (arrays or scalars) for pass speed, stops, braking and GPS quality."""
        t = np.atleast_1d(np.asarray(t_s, float))
        nan = np.full(t.shape, np.nan)
        def as_arr(v: Any) -> np.ndarray:
            if v is None:
                return nan
            a = np.asarray(v, float)
            # already a float array of the right shape (the batched stage): copy, no broadcast machinery
            return a.copy() if a.shape == t.shape else np.broadcast_to(a, t.shape).astype(float)
        st = self._bus(bus)
        if t.size:
            st.gps_until_s = max(st.gps_until_s, float(np.nanmax(t)))
        st.gps_t.append(t)
        st.gps_clean = False
        st.gps_v.append(as_arr(speed_mps))
        st.gps_h.append(as_arr(hdop))
        st.gps_lat.append(as_arr(lat))
        st.gps_lon.append(as_arr(lon))

    def on_gap(self, bus: str) -> None:
        """The sender said data is missing (e.g. spool overflow): release what is buffered now and
        reset the filter before the next block, rather than waiting for the watermark."""
        st = self._bus(bus)
        self._release(st, final=True)
        st.reset_next = True

    def add_crossings(self, crossings: Iterable[Any]) -> list[Pass]:
        """Queue matcher crossings; returns the passes that are ready now."""
        for c in crossings:
            st = self._bus(c.bus_id)
            if float(c.t_enter_s) < st.exits_until_s - ORDER_SLACK_S:
                # the matcher's chainage is monotone per bus, so this should not happen; if it does,
                # the record may have been trimmed already (shorter lead-in or no reconstruction)
                self.stats["crossings_out_of_order"] += 1
                log.debug("bus %s: crossing %s enters at %.1f s, before the exit %.1f s of an earlier one",
                          st.bus_id, c.segment_id, float(c.t_enter_s), st.exits_until_s)
            st.exits_until_s = max(st.exits_until_s, float(c.t_exit_s))
            st.crossings.append(c)
        return self.poll()

    def poll(self) -> list[Pass]:
        out: list[Pass] = []
        for st in self._buses.values():
            if st.crossings:
                out.extend(self._emit(st, final=False))
        return out

    def flush(self, bus: str | None = None) -> list[Pass]:
        """End of data (or of a bus's run): release every buffered block and build every pass."""
        out: list[Pass] = []
        for st in ([self._bus(bus)] if bus is not None else list(self._buses.values())):
            self._release(st, final=True)
            out.extend(self._emit(st, final=True))
        return out

    def overall_a_wz(self, bus: str) -> float:
        """a_wz over everything processed for the bus (settling samples excluded)."""
        st = self._buses.get(bus)
        if st is None or st.totals[2] <= 0:
            return float("nan")
        return math.sqrt(st.totals[0] / st.totals[2])

    def bus_ids(self) -> list[str]:
        return sorted(self._buses)

    def retained_chunks(self, bus: str) -> int:
        return len(self._bus(bus).chunks)

    # --- processing -----------------------------------------------------------------------
    def _release(self, st: _BusState, final: bool) -> None:
        for key in sorted(st.buffer):
            b = st.buffer[key]
            contiguous = (st.processed_until_s is None and b.seq == 1) or (st.processed_until_s is not None and (
                (b.seq is not None and st.last_seq is not None and b.seq == st.last_seq + 1)
                or abs(b.t0_s - st.processed_until_s) <= 0.5 / b.rate_hz
            ))
            if not (final or contiguous or b.t0_s <= st.watermark_s - self.lateness_s):
                break
            del st.buffer[key]
            self._process(st, b)

    def _process(self, st: _BusState, b: _Block) -> None:
        self.stats["blocks"] += 1
        dt = 1.0 / b.rate_hz
        if st.processed_until_s is not None and b.t0_s < st.processed_until_s - 0.5 * dt:
            self.stats["late_dropped"] += 1  # overlaps what was processed (clock step back)
            log.warning("bus %s: accel block t0=%.3f s overlaps processed data: not used", st.bus_id, b.t0_s)
            return
        if st.rate_hz != b.rate_hz:
            if not (b.rate_hz >= MIN_FS_HZ):  # the W_k design needs fs ≥ 100 Hz: a gap, not a crash
                self.stats["rejected"] += 1
                log.error("bus %s: accel block t0=%.3f s not used: rate %g Hz below the %g Hz W_k needs",
                          st.bus_id, b.t0_s, b.rate_hz, MIN_FS_HZ)
                st.zi, st.reset_next = None, True
                st.processed_until_s = b.t_end_s
                return
            st.rate_hz = b.rate_hz
            st.reset_next = True
        if st.processed_until_s is None or abs(b.t0_s - st.processed_until_s) > 1.5 * dt:
            st.reset_next = True
        if b.seq is not None and st.last_seq is not None and b.seq != st.last_seq + 1:
            st.reset_next = True
        x = b.samples - G if b.gravity_included else b.samples
        finite = np.isfinite(x)
        if finite.all():
            runs = [(0, x.size)]
        else:  # NaN runs are gaps: split, reset after each
            edges = np.flatnonzero(np.diff(np.concatenate(([0], finite.astype(np.int8), [0]))))
            runs = list(zip(edges[0::2], edges[1::2]))
        for k, (i0, i1) in enumerate(runs):
            if k > 0 or i0 > 0:
                st.reset_next = True
            self._process_run(st, b.t0_s + i0 * dt, dt, x[i0:i1])
        st.processed_until_s = b.t_end_s
        st.last_seq = b.seq if b.seq is not None else st.last_seq
        self._maybe_trim(st)

    def _process_run(self, st: _BusState, t0: float, dt: float, x: np.ndarray) -> None:
        sos, zi_unit = sos_and_zi(st.rate_hz)
        if st.reset_next:
            st.zi = zi_unit * float(x[: dc_len(st.rate_hz, x.size)].mean())
            st.settle_until_s = t0 + SETTLE_S
            st.reset_next = False
            self.stats["resets"] += 1
        zi0 = np.array(st.zi)   # the state before the block (kept by the chunk; sosfilt may reuse its zi)
        y, st.zi = signal.sosfilt(sos, x, zi=zi0.copy())
        self._append(st, t0, dt, y[None, :], np.array([st.settle_until_s]), x[None, :], zi0[:, None, :])

    def _append(self, st_or_list: Any, t0: Any, dt: float, y: np.ndarray, settle_until: np.ndarray,
                raw: np.ndarray, zi_before: np.ndarray) -> None:
        """Weighted blocks y (k buses × n) → one chunk per bus (vectorised over buses): the block's
        totals go into the bus's running totals; the chunk keeps the totals and the filter state
        at its start (zi_before: sections × k × 2) and its raw samples, copied per bus so that one
        bus's chunk never pins the memory of a whole batch."""
        sts = st_or_list if isinstance(st_or_list, list) else [st_or_list]
        t0 = np.atleast_1d(np.asarray(t0, float))
        n = y.shape[1]
        t = t0[:, None] + dt * np.arange(n)[None, :]
        settling = t < settle_until[:, None]
        valid = ~settling
        y2 = y * y
        sums = np.stack((np.where(valid, y2 * dt, 0.0).sum(axis=1), np.where(valid, y2 * y2 * dt, 0.0).sum(axis=1),
                         valid.sum(axis=1) * dt, settling.sum(axis=1) * dt), axis=1)  # (k, 4)
        base = np.stack([st.totals for st in sts])  # (k, 4)
        codes, offset, step = quantise(raw)
        state = np.concatenate((base, settle_until[:, None], offset[:, None], step[:, None],
                                np.moveaxis(zi_before, 1, 0).reshape(len(sts), -1)), axis=1)
        totals = base + sums
        rate_hz = 1.0 / dt
        for j, st in enumerate(sts):
            st.totals = totals[j].copy()
            st.chunks.append(_Chunk(float(t0[j]), dt, st.rate_hz if st.rate_hz is not None else rate_hz,
                                    state[j].copy(), codes[j].copy()))
            st.chunk_t0.append(float(t0[j]))
            st.chunk_end.append(float(t0[j]) + n * dt)

    def add_accel_many(self, bus_ids: list[str], t0_s: Any, rate_hz: float, samples: np.ndarray, seqs: Any = None) -> None:
        """Blocks of many buses at one rate and length, filtered in ONE sosfilt call.

        Buses whose block follows on from what was processed (the live steady state) take the
        vectorised path; any other block (first of a bus, gap, out of order, NaN) goes through the
        per-bus buffer exactly as `add_accel` — same result, just slower."""
        x = np.asarray(samples, float)
        t0 = np.asarray(t0_s, float)
        seq = [None] * len(bus_ids) if seqs is None else list(seqs)
        dt = 1.0 / rate_hz
        fast, slow = [], []
        for j, bus in enumerate(bus_ids):
            st = self._bus(bus)
            ok = (not st.buffer and st.processed_until_s is not None and st.rate_hz == rate_hz and not st.reset_next
                  and st.zi is not None and abs(t0[j] - st.processed_until_s) <= 0.5 * dt
                  and (seq[j] is None or st.last_seq is None or seq[j] == st.last_seq + 1))
            (fast if ok else slow).append(j)
        if fast:
            rows = np.asarray(fast)
            xb = x[rows]
            finite = np.isfinite(xb).all(axis=1)
            if not finite.all():
                slow += [int(r) for r in rows[~finite]]
                rows, xb = rows[finite], xb[finite]
        if fast and rows.size:
            sts = [self._bus(bus_ids[j]) for j in rows]
            sos, _ = sos_and_zi(rate_hz)
            zi = np.stack([st.zi for st in sts], axis=1)  # (n_sections, k, 2)
            y, zi1 = signal.sosfilt(sos, xb, axis=1, zi=zi.copy())
            for k, st in enumerate(sts):
                st.zi = zi1[:, k, :].copy()   # a copy: a view would pin the batch's state array
            self._append(sts, t0[rows], dt, y, np.array([st.settle_until_s for st in sts]), xb, zi)
            for k, j in enumerate(rows):
                st = sts[k]
                st.processed_until_s = float(t0[j] + x.shape[1] * dt)
                st.last_seq = seq[j] if seq[j] is not None else st.last_seq
                st.watermark_s = max(st.watermark_s, st.processed_until_s)
                self._maybe_trim(st)
            self.stats["blocks"] += int(rows.size)
        for j in sorted(slow):
            self.add_accel(bus_ids[j], float(t0[j]), rate_hz, x[j], seq=seq[j])

    def _maybe_trim(self, st: _BusState) -> None:
        """Trim now and then (every 8 blocks), not on every block: trimming consolidates the GPS
        fixes. (Every 32 blocks kept up to 32 s more than needed: a third more at ≈ 80 s kept.)"""
        if len(st.chunks) % 8 == 0:
            self._trim(st)

    def _trim(self, st: _BusState) -> None:
        if st.processed_until_s is None:
            return
        # Keep retain_s behind the slower of the two streams: when GPS lags the acceleration (a
        # replay as fast as possible, a congested link), the crossings for data already processed
        # are still to come, and trimming by acceleration time alone would lose their samples.
        # Bounded: never more than MAX_GPS_WAIT_S behind the acceleration (a bus whose GPS is dead).
        horizon = min(st.processed_until_s, max(st.gps_until_s, st.processed_until_s - MAX_GPS_WAIT_S)) - self.retain_s
        # A bus's crossings come in time order (the matcher's chainage is monotone): no future
        # crossing enters before the newest exit seen (less a slack for the boundary timing), so
        # its record (from LEAD_MAX_S before its entry) starts after that. retain_s is only the
        # bound for a bus without crossings (standing, off the network, a matcher far behind).
        horizon = max(horizon, st.exits_until_s - ORDER_SLACK_S - LEAD_MAX_S)
        if st.crossings:  # a pending crossing keeps its lead-in too (the reconstruction's record)
            horizon = min(horizon, min(c.t_enter_s for c in st.crossings) - LEAD_MAX_S)
        k = bisect.bisect_right(st.chunk_end, horizon)
        if k > 0:
            del st.chunks[:k]
            del st.chunk_t0[:k]
            del st.chunk_end[:k]
        if st.gps_t:
            self._gps(st)  # consolidates
            # fixes from 10 s before the horizon, and the two fixes before those: a record's speed is
            # interpolated between the fixes around its start, and a fix without a speed takes it
            # from its neighbours — a bus that stood (no fixes for a while) still has them
            start = max(0, int(np.searchsorted(st.gps_t[0], horizon - 10.0, side="left")) - 2)
            for lst in (st.gps_t, st.gps_v, st.gps_h, st.gps_lat, st.gps_lon):
                lst[0] = lst[0][start:]

    @staticmethod
    def _gps(st: _BusState) -> tuple[np.ndarray, ...]:
        """Consolidate the bus's fixes: sorted by time, duplicates (same t) removed."""
        # checked once per new batch of fixes, not on every call (every pass and every trim asks)
        if not st.gps_clean and (len(st.gps_t) > 1 or (st.gps_t and np.any(np.diff(st.gps_t[0]) <= 0))):
            arrs = [np.concatenate(lst) for lst in (st.gps_t, st.gps_v, st.gps_h, st.gps_lat, st.gps_lon)]
            _, idx = np.unique(arrs[0], return_index=True)
            for lst, a in zip((st.gps_t, st.gps_v, st.gps_h, st.gps_lat, st.gps_lon), arrs):
                lst[:] = [a[idx]]
        st.gps_clean = True  # one sorted array now (slicing it in _trim keeps it so)
        if not st.gps_t:
            return tuple(np.empty(0) for _ in range(5))
        return st.gps_t[0], st.gps_v[0], st.gps_h[0], st.gps_lat[0], st.gps_lon[0]

    def _emit(self, st: _BusState, final: bool) -> list[Pass]:
        ready, waiting = [], []
        for c in st.crossings:
            if final or self._record_complete(st, c):
                ready.append(c)
            else:
                waiting.append(c)
        st.crossings = waiting
        ready.sort(key=lambda c: (c.t_enter_s, c.segment_id))
        out = [self._build(st, c) for c in ready]
        self.stats["passes"] += len(out)
        if out or final:
            # what the built passes held can go now; with nothing built, the trim waits for the
            # next `_maybe_trim` (every 8 blocks): poll() asks every bus with a pending crossing on
            # every batch, and trimming each of them every time was ≈ 4 % of a worker's CPU
            self._trim(st)
        return out

    # --- pass building --------------------------------------------------------------------
    def _build(self, st: _BusState, c: Any) -> Pass:
        r = self.rules
        ta, tb = float(c.t_enter_s), float(c.t_exit_s)
        span = max(tb - ta, 1e-9)
        d = st.cum(tb) - st.cum(ta)
        s2, s4, valid_s, settling_s = (max(float(v), 0.0) for v in d)
        bri = math.sqrt(s2 / valid_s) if valid_s > 0 else float("nan")
        vdv = s4 ** 0.25 if valid_s > 0 else float("nan")
        coverage = min(valid_s / span, 1.0)
        missing = max(span - valid_s - settling_s, 0.0) / span

        speed_mps, speed_sd, min_v, min_accel, hdop_med = self._gps_stats(st, ta, tb, c)
        speed_kmh = speed_mps * 3.6
        bus_type = self.bus_types.get(st.bus_id, self.default_bus_type)
        table = self.tables.get(bus_type) or self.tables.get("default") or PAPER_TABLE8

        se, sx = float(getattr(c, "sigma_enter_s", 0.0) or 0.0), float(getattr(c, "sigma_exit_s", 0.0) or 0.0)
        sigma_t = math.hypot(se, sx)
        gq = float(getattr(c, "gps_quality", 1.0))
        flags: set[str] = set()
        # the table knows where its b1(v) was measured (its speed policy: interpolated = ok;
        # extrapolated or refused = flagged); FlagRules' 10–80 km/h (Table 8) for a table without one
        if hasattr(table, "speed_flag"):
            out_of_range = str(np.ravel(table.speed_flag(np.array([speed_kmh])))[0]) != "ok"
        else:
            out_of_range = not (r.speed_min_kmh <= speed_kmh <= r.speed_max_kmh)
        if out_of_range:
            flags.add("speed_out_of_range")
        if math.isfinite(min_v) and min_v < r.stop_speed_mps:
            flags.add("stop_inside")
        if math.isfinite(min_accel) and min_accel < -r.hard_brake_mps2:
            flags.add("hard_braking")
        if missing > r.max_missing_frac:
            flags.add("accel_gap")
        if settling_s / span > r.max_settling_frac:
            flags.add("filter_settling")
        if (math.isfinite(gq) and gq < r.min_gps_quality) or (math.isfinite(hdop_med) and hdop_med > r.max_hdop) \
                or sigma_t > r.max_sigma_t_frac * span:
            flags.add("poor_gps")
        if not bool(getattr(c, "complete", True)) or coverage < r.min_coverage:
            flags.add("partial_coverage")
        ratio = RatioEstimator(table).estimate(PassSignal(bri_m_s2=bri, speed_kmh=speed_kmh, speed_sd_kmh=speed_sd * 3.6))
        # The profile reconstruction — with its record, two thirds of a pass's CPU — only for a usable
        # pass: a flagged one never reaches the map, the fleet fit or the accuracy rows (docs/estimators.md).
        if flags:
            recon = NAN_ESTIMATE
        else:
            recon = self.reconstruction.estimate(self._signal(st, ta, tb, bri, speed_kmh, speed_sd * 3.6, self._trail_s(c)))
        iri, sigma = recon if self.estimator == "reconstruction" else ratio
        return Pass(
            segment_id=str(c.segment_id), bus_id=st.bus_id, t_enter_ns=time_key_ns(ta), t_exit_ns=time_key_ns(tb),
            bus_type=bus_type, speed_kmh=speed_kmh, speed_sd_kmh=speed_sd * 3.6, coverage=coverage, gps_quality=gq,
            sigma_t_s=sigma_t, bri_m_s2=bri, vdv_m_s175=vdv, iri_m_per_km=iri, iri_sigma=sigma,
            ride_quality_class=ride_quality_class(bri) if math.isfinite(bri) else "",
            lta_class=lta_class(iri) if math.isfinite(iri) else "", flags=order_flags(flags),
            iri_ratio_m_per_km=ratio.iri_m_per_km, iri_ratio_sigma=ratio.sigma_m_per_km,
            iri_reconstruction_m_per_km=recon.iri_m_per_km, iri_reconstruction_sigma=recon.sigma_m_per_km,
            estimator=self.estimator,
        )

    def _record_complete(self, st: _BusState, c: Any) -> bool:
        """A pass is built once its trailing record is processed and the GPS fixes that place it
        have arrived (one fix past it): until then its reconstruction would depend on arrival order.
        A bus whose GPS stops waits at most MAX_GPS_WAIT_S of acceleration longer (or the flush)."""
        if st.processed_until_s is None:
            return False
        need = float(c.t_exit_s) + self._trail_s(c)
        return st.processed_until_s >= need and (st.gps_until_s >= need + 1.0 or st.processed_until_s >= need + MAX_GPS_WAIT_S)

    @staticmethod
    def _trail_s(c: Any) -> float:
        """How long past its exit a crossing waits for its trailing record (TRAIL_M of travel)."""
        v = float(getattr(c, "mean_speed_mps", float("nan")))
        if not (math.isfinite(v) and v > 0):
            length = float(getattr(c, "length_m", float("nan")))
            v = length / max(float(c.t_exit_s) - float(c.t_enter_s), 1e-9) if math.isfinite(length) else float("nan")
        return min(TRAIL_M / v, TRAIL_MAX_S) if math.isfinite(v) and v > 0 else TRAIL_MAX_S

    def _signal(self, st: _BusState, ta: float, tb: float, bri: float, speed_kmh: float, speed_sd_kmh: float,
                trail_s: float) -> PassSignal:
        """The pass as the estimators see it: BRI and speed, and the raw record around [ta, tb]
        (the contiguous run of kept samples that covers the pass) with the bus's position at every
        sample, integrated from the GPS speed."""
        base = PassSignal(bri_m_s2=bri, speed_kmh=speed_kmh, speed_sd_kmh=speed_sd_kmh)
        # a fixed window (not "whatever is kept"): the same pass gives the same record live, replayed
        # or re-sent, whatever else had arrived when it was built
        rec = self._raw_record(st, ta, tb, LEAD_MAX_S, trail_s)
        if rec is None:
            return base                      # a gap inside the pass: nothing to reconstruct
        t0, dt, raw = rec
        tg, vg = self._speed_series(st)
        ok = np.isfinite(vg) & (tg < tb + trail_s + GPS_PLACE_S)
        if np.count_nonzero(ok) < 2:
            return base
        t = t0 + dt * np.arange(raw.size)
        v = np.interp(t, tg[ok], vg[ok])
        x = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)))
        start, end = np.interp([ta, tb], t, x)
        return PassSignal(bri_m_s2=bri, speed_kmh=speed_kmh, speed_sd_kmh=speed_sd_kmh, acc_m_s2=raw, fs_hz=1.0 / dt,
                          x_m=x, start_m=float(start), end_m=float(end))

    @staticmethod
    def _raw_record(st: _BusState, ta: float, tb: float, lead_s: float, trail_s: float) -> tuple[float, float, np.ndarray] | None:
        """Raw samples from ta − lead_s to tb + trail_s (or as far as kept) of the contiguous run of
        chunks (no gap, no rate change) that covers [ta, tb]; (t0, dt, samples), or None."""
        i = bisect.bisect_right(st.chunk_end, ta - lead_s)
        j = bisect.bisect_left(st.chunk_t0, tb + trail_s)
        chunks = [c for c in st.chunks[i:j] if c.size]
        if not chunks:
            return None
        t0s = np.array([c.t0 for c in chunks])
        dts = np.array([c.dt for c in chunks])
        ends = t0s + dts * np.array([c.size for c in chunks])
        # a new run where a chunk does not follow on from the previous one
        cut = np.flatnonzero((np.abs(t0s[1:] - ends[:-1]) > 0.5 * dts[1:]) | (dts[1:] != dts[:-1])) + 1
        starts, stops = np.concatenate(([0], cut)), np.concatenate((cut, [len(chunks)]))
        for a, b in zip(starts, stops):
            if t0s[a] <= ta and ends[b - 1] >= tb:
                dt, t0 = float(dts[a]), float(t0s[a])
                raw = np.concatenate([c.raw for c in chunks[a:b]])
                k0 = max(0, int(math.floor((ta - lead_s - t0) / dt)))
                k1 = min(raw.size, int(math.ceil((tb + trail_s - t0) / dt)) + 1)
                return t0 + k0 * dt, dt, raw[k0:k1]
        return None

    def _speed_series(self, st: _BusState) -> tuple[np.ndarray, np.ndarray]:
        """The bus's GPS speed per fix; fixes without one get it from positions (as `_gps_stats`)."""
        t, v, _h, lat, lon = self._gps(st)
        v = v.copy()
        need = ~np.isfinite(v)
        if need.any() and t.size > 1:
            dist = _haversine(lat[:-1], lon[:-1], lat[1:], lon[1:])
            vv = dist / np.maximum(np.diff(t), 1e-9)
            derived = np.concatenate(([vv[0]], 0.5 * (vv[:-1] + vv[1:]), [vv[-1]])) if vv.size > 1 else np.repeat(vv, 2)
            v[need] = derived[need]
        return t, v

    def _gps_stats(self, st: _BusState, ta: float, tb: float, c: Any) -> tuple[float, float, float, float, float]:
        """Mean speed, speed sd, min speed and min dv/dt (braking) inside [ta, tb], median HDOP."""
        t, v, h, lat, lon = self._gps(st)
        mean = float(getattr(c, "mean_speed_mps", float("nan")))
        if t.size == 0:
            return mean, float("nan"), float("nan"), float("nan"), float("nan")
        v = v.copy()
        need = ~np.isfinite(v)
        if need.any() and t.size > 1:  # speed not reported: from positions (haversine)
            dist = _haversine(lat[:-1], lon[:-1], lat[1:], lon[1:])
            vv = dist / np.maximum(np.diff(t), 1e-9)
            derived = np.concatenate(([vv[0]], 0.5 * (vv[:-1] + vv[1:]), [vv[-1]])) if vv.size > 1 else np.repeat(vv, 2)
            v[need] = derived[need]
        inside = (t >= ta) & (t <= tb)
        vin = v[inside]
        vin = vin[np.isfinite(vin)]
        if not math.isfinite(mean):
            mean = float(vin.mean()) if vin.size else float("nan")
        sd = float(vin.std(ddof=1)) if vin.size > 1 else (0.0 if vin.size == 1 else float("nan"))
        vmin = float(vin.min()) if vin.size else float("nan")
        # braking: derivative between consecutive fixes whose interval overlaps the pass
        ok = np.isfinite(v)
        tt, vv2 = t[ok], v[ok]
        amin = float("nan")
        if tt.size > 1:
            acc = np.diff(vv2) / np.maximum(np.diff(tt), 1e-9)
            ov = (tt[1:] > ta) & (tt[:-1] < tb)
            if ov.any():
                amin = float(acc[ov].min())
        hin = h[inside]
        hin = hin[np.isfinite(hin)]
        return mean, sd, vmin, amin, float(np.median(hin)) if hin.size else float("nan")


def _haversine(lat1: np.ndarray, lon1: np.ndarray, lat2: np.ndarray, lon2: np.ndarray) -> np.ndarray:
    r = 6371008.8
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(lon2 - lon1)
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * r * np.arcsin(np.sqrt(np.clip(a, 0, 1)))
