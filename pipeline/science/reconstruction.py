"""IRI from one pass's seat acceleration: deconvolve by the quarter-bus, then run the golden car.

Method (docs/science.md "Profile reconstruction"; SCIENCE.md §9):
1. The record (≈ 30 m before to ≈ 20 m past the segment) has its mean removed and a Tukey taper of
   ``taper_m`` metres at each end (the FFT treats the record as periodic).
2. Time-domain deconvolution: Z_r(f) = A(f) · T(f) / H_seat(f), with H_seat the quarter-bus's
   road-input → seat-acceleration transfer function (``quarter_bus.transfer_function``). T(f) is
   the band: 1 inside the usable band, a raised-cosine taper in log f over ``edge_octaves`` at each
   edge, 0 outside. The usable band is [f_lo, f_hi] ∩ [0.3, 15] Hz ∩ f ≤ 2.5 · v_mean cycles/m:
   the contiguous run around 2 Hz where the Welch PSD of the record is ≥ ``snr`` × the sensor-noise
   PSD (white, 2σ²/fs one-sided). This is a truncated (band-limited) inverse: no division where
   |H| is small or the signal is buried in noise.
3. z_r(t) is put onto the bus's positions x(t) (any speed history) and resampled to a uniform
   ``dx_m`` grid, then the tyre-patch average is undone in space: divide by sinc(n · 0.304 m) for
   n ≤ 2.5 cycles/m (|sinc| ≥ 0.28 there), keeping only that spatial band.
4. The golden car (``iri.rectified_slope``, ASTM E1926; initialised on the record's first 11 m, so
   its transient has died out by the segment start 30 m later) runs over the reconstruction;
   IRI_band = 1000 · mean |ż_s − ż_u| over [start, end).
5. Band correction: the golden car also responds to wavelengths the bus does not show (below
   f_lo / v and above 2.5 cycles/m). In-band golden-car power P_in from the reconstruction's own
   slope periodogram; out-of-band power P_out from a power law S(n) = a·n^b fitted (log-binned)
   inside the flat part of the band, b held to −1.5…0.5 (real roads: w 1.5–3.5);
   ``band_fraction`` = P_in / (P_in + P_out) and IRI = IRI_band / √band_fraction (a power ratio
   applied to a mean of rectified values: exact for Gaussian slopes).

Uncertainty model (1 σ, m/km, combined in quadrature as relative terms):
* noise: the sensor-noise PSD propagated through |T/H|² and the golden car gives the noise power
  P_n on the golden-car output; relative to the in-band output power P_s the mean rectified value
  is biased by ≈ P_n / (2 P_s) and scattered by ≈ √(P_n / P_s / N_eff), N_eff = L / 2 m; both kept;
* band: the extrapolated (unobserved) power is trusted to ±50 %: ½ · 0.5 · (1 − band_fraction);
* model: a bus-parameter mismatch allowance ``model_rel`` (default 2.2 %: the per-pass error of a
  bus whose seven parameters are each off by up to ±3 %, measured in
  tests/pipeline/science/test_reconstruction.py; not derived from the signal).
This is a 1 σ estimate; a 90 % interval is ± 1.645 σ.

Seat position (``seat_ahead_m``, ``wheelbase_m``; default 0: the seat over the rear axle, the
quarter-bus as is). A seat a distance d ahead of the rear axle on a wheelbase L rides a body point
that moves as (1 − a) × the rear corner + a × the front corner, a = d / L, and the front axle runs
over the same road L metres ahead. Both corners taken as the quarter-bus (exact for a dynamic index
of 1 and equal corners), the seat's response is H_q(f) applied to the mixed road
u(x) = (1 − a)·z(x) + a·z(x + L). So step 2 divides by H_q in time and step 3 divides the mix out
*in space*, U(n) = Z(n)·(1 − a + a·e^{j2πnL}), where the wheelbase is a fixed distance whatever the
speed history (an earlier version divided by H_q(f)·(1 − a + a·e^{j2πfL/v̄}) in time, with the
record's mean speed v̄: on the realistic demo's exact records, passes whose speed varies read
+5.6 % (median) that way, +1.3 % in space; docs/estimators.md). Dividing by H_q alone under-reads
such a seat by ≈ 16 % for d = 1 m, L = 5.9 m (docs/estimators.md "Model mismatch: half-bus vs
quarter-bus"); both numbers are the bus type's geometry, not fitted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal.windows import hann

from busride.core.errors import UserError
from busride.pipeline.science.iri import BASE_M, SPEED_MPS, golden_car_matrices, rectified_slope
from busride.pipeline.science.quarter_bus import QuarterBusParams, transfer_function

if TYPE_CHECKING:
    from busride.pipeline.science.calibration import CalibrationTable

__all__ = ["Reconstruction", "ReconstructionError", "reconstruct_iri", "ride_estimates"]

F_MIN_HZ = 0.3
F_MAX_HZ = 15.0
N_MAX_CYC_M = 2.5
PIVOT_HZ = 2.0
SEAT_MAX_SHARE = 0.4      # |1 − a + a·e^{jφ}| ≥ 1 − 2a: near mid-wheelbase the seat's response has zeros
LAW_RANGE = (-1.5, 0.5)   # exponent of the slope PSD, 2 − w, for waviness w of 1.5–3.5


class ReconstructionError(UserError, ValueError):
    """A pass that cannot be reconstructed (bad samples, too short a record, segment outside it)."""


@dataclass(frozen=True)
class Reconstruction:
    iri_m_per_km: float          # band-corrected golden-car IRI over the segment
    sigma_m_per_km: float        # 1 σ uncertainty (see the module docstring)
    iri_band_m_per_km: float     # golden car on the reconstruction alone (no band correction)
    band_fraction: float         # share of the golden-car power inside the observed band
    band_hz: tuple[float, float]
    distance_m: np.ndarray = field(repr=False)      # reconstruction grid (m, same origin as the segment)
    elevation_m: np.ndarray = field(repr=False)     # reconstructed road profile in the band


@lru_cache(maxsize=1)
def _golden_car_poles() -> tuple[np.ndarray, np.ndarray]:
    """The golden car's z_s' − z_u' response to slope in partial fractions: Σ_k r_k / (jω − λ_k), λ the
    eigenvalues of A and r_k = (V[0,k] − V[2,k]) · (V⁻¹ b)_k (A = V Λ V⁻¹, distinct poles)."""
    a, b = golden_car_matrices()
    lam, v = np.linalg.eig(a)
    c = np.linalg.solve(v, b.astype(complex))
    return lam, (v[0] - v[2]) * c


def _golden_car_gain(n: np.ndarray) -> np.ndarray:
    """|z_s' − z_u'| per unit slope at spatial frequency n, including the 250 mm moving average.
    (jωI − A)⁻¹ b by the poles, not a 4 × 4 solve per frequency: the same within 1e-9 relative (1e-14
    absolute, where the gain is near 0), a third of a reconstruction's time less (one such gain per
    pass, on its record's own frequency grid; bench/bench_science.py)."""
    lam, r = _golden_car_poles()
    w = 2 * np.pi * SPEED_MPS * np.asarray(n, float)
    x = (r[None, :] / (1j * w[:, None] - lam[None, :])).sum(axis=1)
    return np.abs(x) * np.abs(np.sinc(BASE_M * n))


@lru_cache(maxsize=1)
def _quadrature() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The spatial-frequency grid of the band correction and the golden car's |gain|² on it (the
    same for every pass: computed once)."""
    nq = np.geomspace(0.005, 20.0, 2000)
    return nq, np.gradient(nq), _golden_car_gain(nq) ** 2


def _seat_transfer(params: QuarterBusParams, f: np.ndarray, v_mps: float, seat_ahead_m: float,
                   wheelbase_m: float) -> np.ndarray:
    """Road input under the rear axle → seat acceleration, with the seat ``seat_ahead_m`` ahead of
    the rear axle (module docstring "Seat position"); the quarter-bus alone when that is 0."""
    h = transfer_function(params, f)
    if seat_ahead_m == 0:
        return h
    a = seat_ahead_m / wheelbase_m
    return h * (1 - a + a * np.exp(2j * np.pi * f * wheelbase_m / v_mps))


def _seat_mix(n: np.ndarray, seat_ahead_m: float, wheelbase_m: float) -> np.ndarray | float:
    """The body point under the seat as a mix of the rear and front corners, per spatial frequency:
    1 − a + a·e^{j2πnL} (the front axle reads the road L ahead); 1 for a seat over the rear axle."""
    if seat_ahead_m == 0:
        return 1.0
    a = seat_ahead_m / wheelbase_m
    return 1 - a + a * np.exp(2j * np.pi * n * wheelbase_m)


def _log_taper(f: np.ndarray, lo: float, hi: float, octaves: float) -> np.ndarray:
    """1 on [lo, hi], raised cosine in log2 f over ``octaves`` outside each edge, 0 beyond.
    (The logarithm and cosine only where the taper is not 0: most of a record's bins lie far above
    the band, and the full-array version was ≈ 0.2 ms of a reconstruction.)"""
    f = np.asarray(f, float)
    out = np.zeros(f.shape)
    near = (f > lo * 2.0 ** -octaves) & (f < hi * 2.0**octaves)
    lf = np.log2(f[near])
    d = np.maximum(np.log2(lo) - lf, lf - np.log2(hi)) / octaves
    out[near] = np.where(d <= 0, 1.0, np.where(d >= 1, 0.0, 0.5 * (1 + np.cos(np.pi * np.clip(d, 0, 1)))))
    return out


def _tukey(m: int, alpha: float) -> np.ndarray:
    """`scipy.signal.windows.tukey(m, alpha)`, m ≥ 2: the same formula, bit for bit, without scipy's
    array-API dispatch (half the cost: it was ≈ 75 µs of a reconstruction). alpha ≥ 1 is scipy's
    Hann (a record shorter than twice the taper), alpha ≤ 0 no taper, as in scipy."""
    if alpha >= 1.0:
        return hann(m, sym=True)
    w = np.ones(m)
    if alpha <= 0:
        return w
    width = int(np.floor(alpha * (m - 1) / 2.0))
    n1 = np.arange(0, width + 1)
    w[: width + 1] = 0.5 * (1 + np.cos(np.pi * (-1 + 2.0 * n1 / alpha / (m - 1))))
    n3 = np.arange(m - width - 1, m)
    w[m - width - 1:] = 0.5 * (1 + np.cos(np.pi * (-2.0 / alpha + 1 + 2.0 * n3 / alpha / (m - 1))))
    return w


@lru_cache(maxsize=8)
def _hann(n: int) -> np.ndarray:
    return hann(n, sym=False)


def _welch(x: np.ndarray, fs: float, nperseg: int, f_max: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """`scipy.signal.welch(x, fs, nperseg=nperseg)` (periodic Hann, 50 % overlap, each frame's mean
    removed, one-sided density), the frames as one strided array and one rfft call: the same values
    (tested against scipy to 1e-12) at a fifth of the time — scipy's general STFT machinery was
    ≈ 0.8 ms of a ≈ 1.9 ms reconstruction (bench/bench_science.py). ``f_max``: only the bins up to
    the first one above it are returned (the band search needs ≈ 40 of 1 025)."""
    step = nperseg - nperseg // 2
    frames = np.lib.stride_tricks.sliding_window_view(x, nperseg)[::step]
    w = _hann(nperseg)
    spec = np.fft.rfft((frames - frames.mean(axis=1, keepdims=True)) * w, axis=1)
    f = np.fft.rfftfreq(nperseg, 1.0 / fs)
    k = f.size if not np.isfinite(f_max) else min(f.size, int(np.searchsorted(f, f_max, side="right")) + 1)
    spec = spec[:, :k]
    p = (spec.real**2 + spec.imag**2).mean(axis=0) / (fs * float(np.sum(w * w)))
    p[1: (None if nperseg % 2 or k < f.size else -1)] *= 2.0   # one-sided: every bin but DC (and Nyquist, n even) twice
    return f[:k], p


def _geomspace(a: float, b: float, num: int) -> np.ndarray:
    """`np.geomspace(a, b, num)` for 0 < a < b (its endpoints exact), without its argument handling."""
    out = a * (b / a) ** (np.arange(num) / (num - 1))
    out[0], out[-1] = a, b
    return out


def _line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares slope and intercept of y on x (`np.polyfit(x, y, 1)`, in closed form)."""
    xm, ym = float(x.mean()), float(y.mean())
    dx = x - xm
    slope = float(np.dot(dx, y - ym) / np.dot(dx, dx))
    return slope, ym - slope * xm


def _usable_band(acc: np.ndarray, fs: float, noise: float, f_top: float, snr: float) -> tuple[float, float]:
    """The contiguous run around 2 Hz where the signal PSD ≥ snr × the noise PSD, within [0.3, f_top]."""
    nper = int(min(acc.size, max(64, 2 ** int(np.log2(fs * 4)))))
    f, p = _welch(acc, fs, nper, f_max=f_top)   # no bin above f_top can be in the band
    ok = (f >= F_MIN_HZ) & (f <= f_top)
    if noise > 0:
        ok &= p >= snr * 2 * noise**2 / fs
    i0 = int(np.argmin(np.abs(f - PIVOT_HZ)))
    if not ok[i0]:
        raise ReconstructionError("no usable band: the seat signal is below the sensor noise around 2 Hz")
    bad = np.flatnonzero(~ok)
    lo_i = bad[bad < i0].max() + 1 if np.any(bad < i0) else 0
    hi_i = bad[bad > i0].min() - 1 if np.any(bad > i0) else f.size - 1
    return max(F_MIN_HZ, float(f[lo_i])), min(f_top, float(f[hi_i]))


def _positions(speed: np.ndarray, n: int, fs: float, x0: float) -> np.ndarray:
    if speed.ndim == 0:
        return x0 + float(speed) * np.arange(n) / fs
    if speed.shape != (n,):
        raise ReconstructionError(f"speed series has {speed.size} samples, acceleration {n}")
    step = 0.5 * (speed[1:] + speed[:-1]) / fs
    return x0 + np.concatenate([[0.0], np.cumsum(step)])


def reconstruct_iri(acc_m_s2: ArrayLike, fs_hz: float, speed_mps: float | ArrayLike, start_m: float, end_m: float,
                    params: QuarterBusParams | None = None, *, x0_m: float = 0.0, noise_m_s2: float = 0.02,
                    dx_m: float = 0.05, snr: float = 2.0, taper_m: float = 8.0, edge_octaves: float = 0.5,
                    model_rel: float = 0.022, seat_ahead_m: float = 0.0, wheelbase_m: float = 0.0) -> Reconstruction:
    """IRI (m/km) of the segment [start_m, end_m) from one pass's seat acceleration.

    ``acc_m_s2``: vertical seat acceleration, gravity removed, uniform at ``fs_hz``; sample 0 is at
    distance ``x0_m`` (same origin as start/end). ``speed_mps``: constant, or one value per sample
    (> 0). The record should reach ≈ 30 m before ``start_m`` and ≈ 20 m past ``end_m``.
    ``noise_m_s2``: the sensor's white-noise RMS (sets the band and the uncertainty).
    ``seat_ahead_m`` / ``wheelbase_m``: the seat's distance ahead of the rear axle and the wheelbase
    (module docstring "Seat position"); 0 / 0 inverts the quarter-bus alone.
    """
    acc = np.asarray(acc_m_s2, float)
    speed = np.asarray(speed_mps, float)
    params = params or QuarterBusParams.paper()
    if acc.ndim != 1 or acc.size < 16 or not np.all(np.isfinite(acc)):
        raise ReconstructionError("acceleration must be a finite 1-D record of at least 16 samples")
    if not (np.isfinite(fs_hz) and fs_hz > 2 * F_MAX_HZ):
        raise ReconstructionError(f"sampling rate must exceed {2 * F_MAX_HZ:g} Hz, got {fs_hz}")
    if not np.all(np.isfinite(speed)) or np.any(speed <= 0):
        raise ReconstructionError("speed must be positive")
    if not (noise_m_s2 >= 0 and np.isfinite(noise_m_s2)):
        raise ReconstructionError(f"noise must be ≥ 0, got {noise_m_s2}")
    if not (np.isfinite(seat_ahead_m) and np.isfinite(wheelbase_m) and wheelbase_m >= 0
            and (0 <= seat_ahead_m <= SEAT_MAX_SHARE * wheelbase_m if wheelbase_m > 0 else seat_ahead_m == 0)):
        raise ReconstructionError(f"seat position: 0 … {SEAT_MAX_SHARE:g} × the wheelbase ahead of the rear axle, got "
                                  f"{seat_ahead_m} m on a wheelbase of {wheelbase_m} m")
    x = _positions(speed, acc.size, fs_hz, x0_m)
    if not (x[0] + 11.0 <= start_m < end_m <= x[-1]):
        raise ReconstructionError(f"segment {start_m:g}–{end_m:g} m is not inside the record {x[0]:.1f}–{x[-1]:.1f} m "
                                  "(with 11 m for the golden car's initialisation)")
    v_mean = float((x[-1] - x[0]) * fs_hz / (acc.size - 1))

    # 1–2: taper, band, time-domain inverse of the seat transfer function.
    a = acc - acc.mean()
    window = _tukey(acc.size, min(1.0, 2 * taper_m / max(x[-1] - x[0], 1e-9)))
    a *= window
    f_lo, f_hi = _usable_band(a, fs_hz, noise_m_s2, min(F_MAX_HZ, N_MAX_CYC_M * v_mean), snr)
    f = np.fft.rfftfreq(acc.size, 1 / fs_hz)
    band_t = _log_taper(f, f_lo, f_hi, edge_octaves)
    # the corners' dynamics in time (the quarter-bus); the seat's position below, in space
    # (only in the band: ≈ 4 % of the record's bins at 750 Hz, and the transfer function was a
    # fifth of a reconstruction's time on all of them)
    inv = np.zeros(f.size, complex)
    live = band_t > 0
    inv[live] = band_t[live] / transfer_function(params, f[live])
    zr_t = np.fft.irfft(np.fft.rfft(a) * inv, n=acc.size)

    # 3: onto the spatial grid; undo the tyre patch average — and the seat's mix of the rear and
    # front axles' roads, a wheelbase apart *in space* whatever the speed history — in the spatial band.
    grid = np.arange(x[0], x[-1] + 1e-9, dx_m)
    zr_x = np.interp(grid, x, zr_t)
    n = np.fft.rfftfreq(grid.size, dx_m)
    nk = int(np.count_nonzero(n <= N_MAX_CYC_M))   # the spatial band: bins 0 … nk − 1 (n ascends)
    tyre = np.sinc(params.tyre_base_m * n[:nk]) * _seat_mix(n[:nk], seat_ahead_m, wheelbase_m)
    spec = np.zeros(n.size, complex)
    spec[:nk] = np.fft.rfft(zr_x)[:nk] / tyre
    spec[0] = 0.0
    elev = np.fft.irfft(spec, n=grid.size)

    # 4: golden car on the reconstruction, averaged over the segment.
    rs, pos = rectified_slope(elev, dx_m)
    pos = pos + grid[0]
    sel = (pos >= start_m) & (pos < end_m)
    if not sel.any():   # e.g. a segment of a few cm: no NaN IRI with a numpy warning, one clear error
        raise ReconstructionError(f"segment {start_m:g}–{end_m:g} m holds no step of the {dx_m:g} m golden-car grid")
    iri_band = 1000.0 * float(rs[sel].mean())

    # 5: band correction. In-band golden-car power from the reconstruction's own slope spectrum;
    # out-of-band power from a power law fitted to it (log-binned, inside the flat part of the band).
    # (the spectrum is 0 outside the spatial band: only its bins, DC excluded, carry power)
    nb = n[1:nk]
    w_x = np.interp(grid, x, window)
    norm = 2.0 * dx_m / max(float(np.sum(w_x**2)), 1e-300)          # one-sided PSD of the windowed record
    slope_psd = np.abs(spec[1:nk]) ** 2 * (2 * np.pi * nb) ** 2 * norm
    p_in = float(np.sum(_golden_car_gain(nb) ** 2 * slope_psd) / (grid.size * dx_m))
    t_sp = _log_taper(nb * v_mean, f_lo, f_hi, edge_octaves)
    fit = (t_sp >= 0.999) & (slope_psd > 0)
    edges = _geomspace(nb[fit].min(), nb[fit].max() * 1.0001, 13) if fit.any() else np.zeros(0)
    idx = np.digitize(nb[fit], edges) - 1
    counts = np.bincount(idx, minlength=edges.size)[: max(edges.size - 1, 0)]
    if np.count_nonzero(counts) < 3:
        raise ReconstructionError("usable band too narrow for the band correction")
    log_n = np.bincount(idx, np.log(nb[fit]), minlength=edges.size)[: edges.size - 1]
    mean_p = np.bincount(idx, slope_psd[fit], minlength=edges.size)[: edges.size - 1]
    good = counts > 0
    ln, lp = log_n[good] / counts[good], np.log(mean_p[good] / counts[good])
    law, icpt = _line(ln, lp)
    if not LAW_RANGE[0] <= law <= LAW_RANGE[1]:
        # Not a road-like spectrum (a tone, a single defect): keep the law in the range of real
        # roads (slope PSD ∝ n^(2−w), w 1.5–3.5) and refit the level alone.
        law = float(np.clip(law, *LAW_RANGE))
        icpt = float(np.mean(lp - law * ln))
    nq, dn, g2 = _quadrature()
    s_fit = np.exp(icpt) * nq**law
    t_q = _log_taper(nq * v_mean, f_lo, f_hi, edge_octaves) * (nq <= N_MAX_CYC_M)
    p_out = float(np.sum((1 - t_q**2) * g2 * s_fit * dn))
    fraction = p_in / (p_in + p_out) if p_in > 0 else 1.0
    p_band = p_in
    iri = iri_band / np.sqrt(fraction)

    # Uncertainty: noise through the inverse and the golden car, band extrapolation, model floor.
    # Noise PSD of the reconstructed slope at spatial frequency n: (2σ²/fs)·|T/H|²·v·(2πn)²/sinc².
    inq = t_q > 0    # the noise passes the inverse only in the band
    nqi = nq[inq]
    hq = np.abs(_seat_transfer(params, nqi * v_mean, v_mean, seat_ahead_m, wheelbase_m))
    tyre_q = np.abs(np.sinc(params.tyre_base_m * nqi))
    noise_slope = (2 * noise_m_s2**2 / fs_hz) * (t_q[inq] / hq) ** 2 * v_mean * (2 * np.pi * nqi) ** 2 / tyre_q**2
    p_noise = float(np.sum(g2[inq] * noise_slope * dn[inq]))
    ratio = p_noise / max(p_band, 1e-300)
    n_eff = max((end_m - start_m) / 2.0, 1.0)
    rel = np.sqrt((ratio / 2) ** 2 + ratio / n_eff + (0.25 * (1 - fraction)) ** 2 + model_rel**2)
    return Reconstruction(float(iri), float(iri * rel), iri_band, float(fraction), (f_lo, f_hi), grid, elev)


def _extend(elev: np.ndarray, dx_m: float, lead_m: float, trail_m: float) -> tuple[np.ndarray, int]:
    """The profile with ``lead_m`` point-reflected before its start and ``trail_m`` after its end
    (the quarter-bus run-in policy: same roughness, continuous elevation and slope)."""
    m0 = int(min(np.ceil(lead_m / dx_m), elev.size - 1))
    m1 = int(min(np.ceil(trail_m / dx_m), elev.size - 1))
    lead = 2 * elev[0] - elev[m0:0:-1]
    trail = 2 * elev[-1] - elev[-2:-m1 - 2:-1]
    return np.concatenate([lead, elev, trail]), m0


def ride_estimates(elev_m: np.ndarray, dx_m: float, speed_mps: float, edges_m: np.ndarray, estimator: str, *,
                   params: QuarterBusParams | None = None, fs_hz: float = 400.0, noise_m_s2: float = 0.02,
                   seed: int = 0, table: "CalibrationTable | None" = None,
                   run_in_s: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """The science check of ``busride ride --estimator``: simulate the quarter-bus over the profile
    (point-reflected 30 m before and 20 m after it, so every interval has its margins), add white
    sensor noise of RMS ``noise_m_s2`` (``seed``), and estimate each interval [edges_i, edges_i+1)
    (m from the first station) with ``reconstruction`` or ``ratio`` (W_k BRI / b1(v) of ``table``).
    Returns (IRI, 1 σ) in m/km per interval; NaN where the interval cannot be reconstructed."""
    from busride.pipeline.science.iri import bin_means
    from busride.pipeline.science.quarter_bus import seat_acceleration
    from busride.pipeline.science.wk import weight
    params = params or QuarterBusParams.paper()
    elev = np.asarray(elev_m, float)
    ext, m0 = _extend(elev, dx_m, 30.0, 20.0)
    acc = seat_acceleration(ext, dx_m, speed_mps, fs_hz, params, run_in_s)
    acc = acc + np.random.default_rng(seed).normal(0.0, noise_m_s2, acc.size)
    x = speed_mps * np.arange(acc.size) / fs_hz - m0 * dx_m         # m from the profile's first station
    edges = np.asarray(edges_m, float)
    if estimator == "ratio":
        if table is None:
            raise ReconstructionError("the ratio estimator needs a calibration table")
        ms, _ = bin_means(weight(acc, fs_hz) ** 2, x, edges)
        iri, sigma = table.iri_from_bri(np.sqrt(ms), np.full(ms.size, speed_mps * 3.6))
        return np.asarray(iri, float), np.asarray(sigma, float)
    if estimator != "reconstruction":
        raise ReconstructionError(f"unknown estimator {estimator!r} (reconstruction or ratio)")
    out = np.full((2, edges.size - 1), np.nan)
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        s = (x >= a - 30.0) & (x <= b + 20.0)
        try:
            r = reconstruct_iri(acc[s], fs_hz, speed_mps, a, b, params, x0_m=float(x[s][0]), noise_m_s2=noise_m_s2)
        except ReconstructionError:
            continue        # e.g. a road so smooth the seat signal is below the noise: NaN, not a guess
        out[:, i] = r.iri_m_per_km, r.sigma_m_per_km
    return out[0], out[1]
