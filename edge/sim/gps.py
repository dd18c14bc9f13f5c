"""GNSS receiver of a bus: 1 Hz fixes with correlated error, multipath outliers and dropouts.

Error model (per bus, drawn from the bus's own random stream):
* horizontal error east/north: first-order Gauss–Markov (``e_k = φ e_{k−1} + √(1−φ²) σ w_k``,
  φ = exp(−Δt/τ)) — GNSS error wanders slowly (atmosphere, orbit, receiver), it is not white;
  started in its stationary distribution, run as one ``lfilter`` over the whole run;
* multipath outliers: with probability ``outlier_prob`` a fix is displaced by 15–60 m in a random
  direction (urban canyons); hdop does *not* always reveal it (only raised ×1.5);
* dropouts: outage episodes (Poisson in time, 5–60 s) with no fix at all, as under a flyover;
* reported speed: the true speed plus white noise (Doppler speed is far better than position
  differences), course from the road geometry plus noise, NaN below 0.5 m/s like most receivers;
* hdop: a slowly varying value in 0.7–1.3 (satellite geometry), raised during outliers.
The bus clock (offset + drift) stamps every record of the bus; see :class:`BusClock`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.signal import lfilter


@dataclass(frozen=True)
class GpsParams:
    rate_hz: float = 1.0
    sigma_m: float = 3.0               # per horizontal axis, stationary σ
    tau_s: float = 60.0                # correlation time of the Gauss–Markov error
    outlier_prob: float = 0.01
    outlier_m: tuple[float, float] = (15.0, 60.0)
    dropouts_per_hour: float = 4.0
    dropout_s: tuple[float, float] = (5.0, 60.0)
    speed_sigma_mps: float = 0.15
    course_sigma_deg: float = 2.0
    hdop_range: tuple[float, float] = (0.7, 1.3)
    alt_m: float = 20.0
    alt_sigma_m: float = 5.0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class BusClock:
    """Bus clock = offset + (1 + drift) · true time (s). The accelerometer samples on this clock."""

    offset_s: float
    drift: float

    def to_bus(self, t_true: np.ndarray) -> np.ndarray:
        return self.offset_s + (1.0 + self.drift) * np.asarray(t_true, float)

    def to_true(self, t_bus: np.ndarray) -> np.ndarray:
        return (np.asarray(t_bus, float) - self.offset_s) / (1.0 + self.drift)


@dataclass
class GpsTrack:
    """All fixes of one bus over the run (arrays, one entry per *delivered* fix)."""

    t_true_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    err_m: np.ndarray           # horizontal error of each fix
    outlier: np.ndarray         # bool
    speed_mps: np.ndarray
    course_deg: np.ndarray
    hdop: np.ndarray
    alt_m: np.ndarray
    n_dropped: int              # fixes lost to dropouts


def _gauss_markov(g: np.random.Generator, n: int, sigma: float, phi: float) -> np.ndarray:
    w = g.standard_normal(n)
    x0 = sigma * w[0]
    rest = lfilter([np.sqrt(1.0 - phi * phi) * sigma], [1.0, -phi], w[1:], zi=[phi * x0])[0]
    return np.concatenate(([x0], rest))


def simulate_track(g: np.random.Generator, params: GpsParams, t_true: np.ndarray, x: np.ndarray, y: np.ndarray,
                   v: np.ndarray, heading_rad: np.ndarray) -> GpsTrack:
    """Fixes at true times ``t_true`` of a bus whose true position/speed/heading are given there."""
    n = t_true.size
    dt = 1.0 / params.rate_hz
    phi = float(np.exp(-dt / params.tau_s))
    ex = _gauss_markov(g, n, params.sigma_m, phi)
    ey = _gauss_markov(g, n, params.sigma_m, phi)
    outlier = g.uniform(size=n) < params.outlier_prob
    r = g.uniform(*params.outlier_m, size=n)
    ang = g.uniform(0, 2 * np.pi, size=n)
    ex = ex + np.where(outlier, r * np.cos(ang), 0.0)
    ey = ey + np.where(outlier, r * np.sin(ang), 0.0)
    lo, hi = params.hdop_range
    hdop = lo + (hi - lo) * (0.5 + 0.5 * np.tanh(_gauss_markov(g, n, 1.0, float(np.exp(-dt / 120.0)))))
    hdop = np.where(outlier, hdop * 1.5, hdop)
    speed = np.maximum(v + params.speed_sigma_mps * g.standard_normal(n), 0.0)
    course = (90.0 - np.degrees(heading_rad) + params.course_sigma_deg * g.standard_normal(n)) % 360.0
    course = np.where(speed < 0.5, np.nan, course)
    alt = params.alt_m + _gauss_markov(g, n, params.alt_sigma_m, phi)
    keep = np.ones(n, bool)
    dur_h = (t_true[-1] - t_true[0]) / 3600.0 if n > 1 else 0.0
    for _ in range(g.poisson(params.dropouts_per_hour * dur_h)):
        t0 = g.uniform(t_true[0], t_true[-1])
        keep &= ~((t_true >= t0) & (t_true < t0 + g.uniform(*params.dropout_s)))
    err = np.hypot(ex, ey)
    return GpsTrack(t_true[keep], (x + ex)[keep], (y + ey)[keep], err[keep], outlier[keep], speed[keep],
                    course[keep], np.round(hdop[keep], 2), alt[keep], int(n - keep.sum()))
