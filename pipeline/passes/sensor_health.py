"""Sensor health per bus from the samples themselves (docs/calibration.md §Sensor health).

The pipeline stage feeds every `AccelChunk` / `GpsFix` it receives to `SensorHealth.observe`; per
bus a few running totals are kept (constant memory: ≈ 3.3 kB per bus at 750 Hz, the Welch
spectrum's bins and one frame's tail of samples; `nbytes`), every step vectorised over the chunk;
the spectrum takes one chunk in SPECTRUM_EVERY (its FFT was most of the cost). The flags:

* ``rate_jitter``: the chunk headers' start times against the nominal rate. For consecutive chunks
  the interval ``t0[k+1] − t0[k]`` should be ``n[k] / rate``; the RMS of the difference, in sample
  periods, over intervals that are not dropouts. Flagged above JITTER_SAMPLES: past about one
  sample the windowing cannot join the chunks (it resets its filter or drops an overlapping chunk).
* ``sample_dropouts``: the share of the expected samples that never came — time gaps between
  chunks of more than half a chunk (the missing span × rate) and NaN samples.
* ``clipping``: the share of samples at the sensor's full scale: runs of ≥ CLIP_RUN equal values at
  the chunk's maximum or minimum (a continuous signal with sensor noise never repeats a value three times at a
  peak; a saturated ADC does).
* ``mount_resonance``: a narrow peak in the seat spectrum. The Welch spectrum (Hann, 512-sample
  frames, no overlap: 1.46 Hz bins at 750 Hz) is compared in the log domain to the fleet's median
  spectrum shape (the buses of the same rate this stage sees, each normalised by its median bin; at
  least MIN_FLEET of them): the log ratio minus its median over RESONANCE_WINDOW bins (≈ 22 Hz)
  removes what is broad (gain, route, speed); a loose mount's resonance (a few bins) stands out.
  Flagged when the peak ratio in RESONANCE_BAND exceeds RESONANCE_RATIO. The band starts at 11.5 Hz,
  above the bus's own body (≈ 1.5 Hz), seat (≈ 2–5 Hz) and wheel-hop (≈ 10 Hz: √((k1 + k2)/μ) of the
  quarter-bus) modes: they differ from bus to bus with its parameters and look narrow at this
  resolution (a healthy bus of ±5 % parameters reached ×2.5 at 4.4 Hz, and judged live ×6.6 at
  8.8 Hz with the band from 7 Hz); a mount resonating below 11.5 Hz cannot be told from the bus's own
  wheel hop. A bus's resonance is judged from RESONANCE_MIN_FRAMES frames on (≈ 5 min of driving):
  earlier, live, a healthy bus reached ×4.0 at 11.7 Hz (the realistic demo city, seeds 1–5, every
  periodic judgement: docs/calibration.md). Chunks with clipped samples stay out of the spectrum
  (clipping's harmonics are not the mount's). A spectrum against itself (its own median filter) does
  not work: the seat spectrum falls by four decades from 3 to 20 Hz,
  and a median filter follows a monotonic slope through a peak. A resonance is visible only where
  the seat moves more than the sensor's noise (in the simulator up to ≈ 18 Hz: it has no engine or
  drivetrain vibration; a real bus excites more).
* ``gps_fix_gaps``: share of the bus's GPS time in gaps of more than GPS_GAP_S between fixes;
  ``gps_hdop``: median HDOP above GPS_HDOP; ``gps_outliers``: share of fixes implying a speed above
  GPS_OUTLIER_MPS from the previous one. Gaps longer than GPS_GAP_MAX_S (a receiver switched off at
  a terminus) are not GPS time.

Thresholds were chosen from measurement (docs/calibration.md: false alarms on the healthy buses of
the realistic scenario, detection of the simulator's injected faults). A flag needs a warm-up
(MIN_ACCEL_S of samples, MIN_GPS_S of GPS time) so a bus that just appeared is not judged on a few chunks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from busride.wire.records import AccelChunk, GpsFix

JITTER_SAMPLES = 0.5       # RMS chunk-boundary error (sample periods) above which ``rate_jitter``
DROPOUT_SHARE = 0.01       # share of expected samples missing above which ``sample_dropouts``
CLIP_SHARE = 1e-4          # share of samples at full scale above which ``clipping``
CLIP_RUN = 3               # equal consecutive values at the extreme that count as clipped (fixed: 3)
RESONANCE_RATIO = 3.0      # narrow-peak ratio (PSD / median-filtered PSD) above which ``mount_resonance``
RESONANCE_WINDOW = 15      # median filter width, bins
RESONANCE_BAND = (11.5, 150.0)  # Hz searched (clipped to 0.45 × rate): above the bus's own body, seat and wheel-hop modes
NPERSEG = 512
SPECTRUM_EVERY = 2         # chunks (of ≥ NPERSEG samples) between two that go into the spectrum
GPS_GAP_S = 5.0            # a gap: no fix for more than this …
GPS_GAP_MAX_S = 120.0      # … and less than this (longer: a receiver switched off at a layover, not a fault)
GPS_GAP_SHARE = 0.30
GPS_HDOP = 4.0
GPS_OUTLIER_MPS = 50.0     # no bus moves 180 km/h: a jump implying more is a bad fix
GPS_OUTLIER_SHARE = 0.02
MIN_ACCEL_S = 120.0        # samples (s) before any accel flag
MIN_GPS_S = 900.0          # GPS time (s) before any GPS flag (outages come in 5–60 s episodes)
MIN_FRAMES = 60            # spectrum frames before a bus is judged or joins the reference: a log-PSD
                           # bin's sd is ≈ 1/√frames, so the largest of ≈ 100 healthy bins stays < ×1.6
RESONANCE_MIN_FRAMES = 150 # frames before a bus's resonance is judged (a bus judged live at 60–150 frames
                           # reached ×4.0 healthy: module doc)
MIN_FLEET = 4              # buses of one rate needed for the fleet's reference spectrum
EVAL_EVERY = 30            # records of a bus between re-evaluations of its flags
_HANN = np.hanning(NPERSEG).astype(np.float32)

#: Every flag this module raises (the per-bus table's ``health`` keeps them beside the pass-based ones).
SAMPLE_FLAGS = ("clipping", "gps_fix_gaps", "gps_hdop", "gps_outliers", "mount_resonance", "rate_jitter",
                "sample_dropouts")


@dataclass
class _Bus:
    """One bus's running totals (a few scalars and two small arrays)."""

    bus_id: str
    rate_hz: float = 0.0
    samples: int = 0               # received
    missing: float = 0.0           # expected but never received (gaps, NaN)
    clipped: int = 0
    intervals: int = 0
    jitter_sq: float = 0.0         # Σ (interval error in samples)²
    last_t0_ns: int | None = None
    last_n: int = 0
    out_of_order: int = 0
    psd: np.ndarray | None = None  # Σ |rfft|² of Hann frames
    frames: int = 0
    chunks: int = 0
    tail: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    fixes: int = 0
    last_fix: tuple[int, float, float] | None = None
    gps_span_s: float = 0.0
    gps_gap_s: float = 0.0
    hdop_hist: np.ndarray = field(default_factory=lambda: np.zeros(21, np.int64))   # 0–0.5, … ≥ 10
    outliers: int = 0
    since_eval: int = 0
    judged: bool = False
    flags: tuple[str, ...] = ()

    def nbytes(self) -> int:
        return (self.psd.nbytes if self.psd is not None else 0) + self.tail.nbytes + self.hdop_hist.nbytes + 200


def _equal_runs_at_extreme(x: np.ndarray) -> int:
    """Samples in runs of ≥ 3 (CLIP_RUN) equal values at the chunk's maximum or its minimum."""
    if x.size < CLIP_RUN:
        return 0
    n = 0
    for v in (x.max(), x.min()):
        at = x == v
        if np.count_nonzero(at) < CLIP_RUN:      # the usual case: a unique peak, nothing clipped
            continue
        trip = at[2:] & at[1:-1] & at[:-2]       # samples j, j+1, j+2 all at the extreme
        mark = np.zeros(x.size, bool)
        mark[:-2] |= trip
        mark[1:-1] |= trip
        mark[2:] |= trip
        n += int(np.count_nonzero(mark))
    return n


def resonance_ratio(psd: np.ndarray, reference: np.ndarray, freqs: np.ndarray,
                    band: tuple[float, float] = RESONANCE_BAND, window: int = RESONANCE_WINDOW) -> tuple[float, float]:
    """(peak ratio, its frequency) of a narrow excess of ``psd`` over ``reference`` in ``band``.

    r = log(psd / reference); the broad part of r (gain, route, speed: a smooth tilt) is its
    median over ``window`` bins; the ratio is exp(max(r − that)) (module doc)."""
    from scipy.ndimage import median_filter

    good = (psd > 0) & (reference > 0)
    if good.sum() < window:
        return 0.0, float("nan")
    r = np.zeros(psd.size)
    r[good] = np.log(psd[good] / reference[good])
    excess = r - median_filter(r, size=window, mode="nearest")
    sel = good & (freqs >= band[0]) & (freqs <= band[1])
    if not sel.any():
        return 0.0, float("nan")
    k = int(np.flatnonzero(sel)[np.argmax(excess[sel])])
    return float(np.exp(excess[k])), float(freqs[k])


class SensorHealth:
    """Per-bus sensor statistics from the records and the flags they raise (module doc)."""

    def __init__(self) -> None:
        self._buses: dict[str, _Bus] = {}
        self._ref: dict[float, np.ndarray] = {}     # rate → the fleet's median spectrum shape
        self._ref_age = 0                           # evaluations since it was computed

    def _reference(self, rate: float) -> np.ndarray | None:
        """The fleet's median spectrum shape at ``rate`` (buses of that rate with ≥ MIN_FRAMES frames; each
        normalised by its own median bin so gains do not weigh in); None below MIN_FLEET buses.
        Recomputed once per round of evaluations (≈ once per EVAL_EVERY records of every bus)."""
        if self._ref_age >= len(self._buses) or rate not in self._ref:
            self._ref_age = 0
            self._ref = {}
        if rate not in self._ref:
            specs = [s.psd / s.frames for s in self._buses.values()
                     if s.rate_hz == rate and s.psd is not None and s.frames >= MIN_FRAMES]
            if len(specs) < MIN_FLEET:
                return None
            a = np.array(specs)
            a /= np.median(a, axis=1, keepdims=True)
            self._ref[rate] = np.median(a, axis=0)
        return self._ref[rate]

    def _bus(self, bus_id: str) -> _Bus:
        st = self._buses.get(bus_id)
        if st is None:
            st = self._buses[bus_id] = _Bus(bus_id)
        return st

    def observe(self, record: Any) -> bool:
        """One record; True when its bus's flags changed (evaluated every EVAL_EVERY records)."""
        if isinstance(record, AccelChunk):
            st = self._bus(record.bus_id)
            self._accel(st, record)
        elif isinstance(record, GpsFix):
            st = self._bus(record.bus_id)
            self._gps(st, record)
        else:
            return False
        st.since_eval += 1
        if st.since_eval < EVAL_EVERY:
            return False
        st.since_eval = 0
        self._ref_age += 1
        new = self._evaluate(st)
        changed = new != st.flags
        st.flags, st.judged = new, True
        return changed

    def just_judged(self, bus_id: str) -> bool:
        """Whether the bus's last observed record triggered a periodic judgement (`observe`)."""
        st = self._buses.get(bus_id)
        return st is not None and st.judged and st.since_eval == 0

    # --- accumulation --------------------------------------------------------------------
    def _accel(self, st: _Bus, c: AccelChunk) -> None:
        x = np.asarray(c.samples, np.float32)
        n = int(x.size)
        rate = float(c.rate_hz)
        if not (rate > 0 and n > 0):
            return
        if rate != st.rate_hz:   # a new rate: the spectrum and the timing restart
            st.rate_hz, st.psd, st.frames, st.tail, st.last_t0_ns = rate, None, 0, np.zeros(0, np.float32), None
        if st.last_t0_ns is not None:
            if c.t0_ns <= st.last_t0_ns:      # late (out of order): it fills a gap counted as missing
                st.out_of_order += 1
                nf = int(np.isfinite(x).sum())
                st.samples += nf
                st.missing = max(0.0, st.missing - nf)
                return                        # its interval and spectrum say nothing in this order
            err = (c.t0_ns - st.last_t0_ns) / 1e9 * rate - st.last_n   # in samples
            if err > 0.5 * st.last_n:          # a gap: whole chunks missing
                st.missing += err
            else:
                st.intervals += 1
                st.jitter_sq += err * err
        st.last_t0_ns, st.last_n = int(c.t0_ns), n
        finite = np.isfinite(x)
        nf = int(finite.sum())
        st.samples += nf
        st.missing += n - nf
        clipped = _equal_runs_at_extreme(x if nf == n else x[finite])
        st.clipped += clipped
        st.chunks += 1
        # a clipped chunk's spectrum has the clipping's harmonics, not the mount's; and one chunk in
        # SPECTRUM_EVERY is plenty for a Welch average over a run (the FFT is most of the cost)
        if clipped == 0 and (n < NPERSEG or st.chunks % SPECTRUM_EVERY == 0):
            self._spectrum(st, x if nf == n else np.where(finite, x, 0.0).astype(np.float32))
        elif st.tail.size:
            st.tail = np.zeros(0, np.float32)

    def _spectrum(self, st: _Bus, x: np.ndarray) -> None:
        buf = np.concatenate((st.tail, x)) if st.tail.size else x
        k = buf.size // NPERSEG
        if k:
            frames = buf[:k * NPERSEG].reshape(k, NPERSEG)
            frames = (frames - frames.mean(axis=1, keepdims=True)) * _HANN   # gravity and offsets out
            f = np.fft.rfft(frames, axis=1)
            spec = (f.real ** 2 + f.imag ** 2).sum(axis=0)
            st.psd = spec if st.psd is None else st.psd + spec
            st.frames += k
        st.tail = buf[k * NPERSEG:].astype(np.float32, copy=True)

    def _gps(self, st: _Bus, f: GpsFix) -> None:
        if math.isfinite(f.hdop):
            st.hdop_hist[min(20, int(max(f.hdop, 0.0) * 2))] += 1
        if st.last_fix is not None:
            t0, lat0, lon0 = st.last_fix
            dt = (f.t_ns - t0) / 1e9
            if dt <= 0:
                return
            st.gps_span_s += dt
            if GPS_GAP_S < dt < GPS_GAP_MAX_S:
                st.gps_gap_s += dt
            elif dt >= GPS_GAP_MAX_S:     # switched off: that time is not GPS time at all
                st.gps_span_s -= dt
            if math.isfinite(f.lat_deg) and math.isfinite(f.lon_deg):
                dy = (f.lat_deg - lat0) * 111_320.0
                dx = (f.lon_deg - lon0) * 111_320.0 * math.cos(math.radians(lat0))
                if math.hypot(dx, dy) / dt > GPS_OUTLIER_MPS:
                    st.outliers += 1
                    return   # judge the next fix against the last good one
        st.fixes += 1
        st.last_fix = (int(f.t_ns), float(f.lat_deg), float(f.lon_deg))

    # --- judgement -----------------------------------------------------------------------
    def metrics(self, bus_id: str) -> dict[str, float]:
        """The bus's health figures (what the flags are decided on)."""
        st = self._buses.get(bus_id)
        if st is None:
            return {}
        nan = float("nan")
        expected = st.samples + st.missing
        out: dict[str, float] = {
            "accel_s": st.samples / st.rate_hz if st.rate_hz else 0.0,
            "jitter_samples_rms": math.sqrt(st.jitter_sq / st.intervals) if st.intervals else nan,
            "dropout_share": st.missing / expected if expected else nan,
            "clip_share": st.clipped / st.samples if st.samples else nan,
            "resonance_ratio": nan, "resonance_hz": nan,
            "gps_fixes": float(st.fixes), "gps_s": st.gps_span_s,
            "gps_gap_share": st.gps_gap_s / st.gps_span_s if st.gps_span_s else nan,
            "gps_outlier_share": st.outliers / (st.fixes + st.outliers) if st.fixes else nan,
            "gps_hdop_median": nan,
        }
        ref = self._reference(st.rate_hz) if st.psd is not None and st.frames >= RESONANCE_MIN_FRAMES else None
        if ref is not None and st.psd is not None:
            freqs = np.fft.rfftfreq(NPERSEG, 1.0 / st.rate_hz)
            band = (RESONANCE_BAND[0], min(RESONANCE_BAND[1], 0.45 * st.rate_hz))
            out["resonance_ratio"], out["resonance_hz"] = resonance_ratio(st.psd / st.frames, ref, freqs, band)
        h = st.hdop_hist
        if h.sum():
            out["gps_hdop_median"] = (int(np.searchsorted(np.cumsum(h), h.sum() / 2.0)) + 0.5) / 2.0
        return out

    def _evaluate(self, st: _Bus) -> tuple[str, ...]:
        return self._judge(self.metrics(st.bus_id))

    @staticmethod
    def _judge(m: dict[str, float]) -> tuple[str, ...]:
        flags = []
        if m.get("accel_s", 0.0) >= MIN_ACCEL_S:
            if m["jitter_samples_rms"] > JITTER_SAMPLES:
                flags.append("rate_jitter")
            if m["dropout_share"] > DROPOUT_SHARE:
                flags.append("sample_dropouts")
            if m["clip_share"] > CLIP_SHARE:
                flags.append("clipping")
            if m["resonance_ratio"] > RESONANCE_RATIO:
                flags.append("mount_resonance")
        if m.get("gps_s", 0.0) >= MIN_GPS_S:
            if m["gps_gap_share"] > GPS_GAP_SHARE:
                flags.append("gps_fix_gaps")
            if m["gps_hdop_median"] > GPS_HDOP:
                flags.append("gps_hdop")
            if m["gps_outlier_share"] > GPS_OUTLIER_SHARE:
                flags.append("gps_outliers")
        return tuple(sorted(flags))

    def flags(self, bus_id: str | None = None) -> Any:
        """One bus's flags (judged now), or {bus: flags} of every bus seen."""
        if bus_id is not None:
            return self._judge(self.metrics(bus_id))
        return {b: self._judge(self.metrics(b)) for b in sorted(self._buses)}

    def evaluate_all(self) -> dict[str, tuple[str, ...]]:
        """Judge every bus once more, now, on the fleet's reference as it stands; {bus: flags} of the
        buses whose flags changed. For the end of a stream: a bus is otherwise judged only every
        EVAL_EVERY of its own records, against the reference of that moment, so its last judgement may
        predate the other buses' spectra (fewer than MIN_FLEET of them: no resonance judged), and which
        records came first depends on how a live run batched them."""
        self._ref, self._ref_age = {}, 0
        changed = {}
        for b, st in sorted(self._buses.items()):
            new = self._evaluate(st)
            if new != st.flags:
                changed[b] = new
            st.flags, st.judged = new, True
        return changed

    def judged(self) -> dict[str, tuple[str, ...]]:
        """{bus: flags} as last judged by `observe` (buses judged at least once)."""
        return {b: s.flags for b, s in sorted(self._buses.items()) if s.judged}

    def unhealthy(self) -> dict[str, list[str]]:
        """{bus: flags} of the buses whose last judgement raised a flag (for status)."""
        return {b: list(f) for b, f in self.judged().items() if f}

    def bus_ids(self) -> list[str]:
        return sorted(self._buses)

    def nbytes(self, bus_id: str) -> int:
        return self._buses[bus_id].nbytes()
