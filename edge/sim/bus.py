"""Seat acceleration of many buses at once: the science core's quarter-bus, run in the time domain.

The quarter-bus (``pipeline.science.quarter_bus.QuarterBusParams.matrices``) is linear and
time-invariant in *time*; speed only enters through the road input. With a time-varying speed the
input is the time series ``z_r(t_k) = h̄(x(t_k))`` (h̄: the profile smoothed by the tyre's 304 mm
moving average, x(t): the bus's chainage), sampled at a fixed rate. A fixed-rate exact
discretisation (matrix exponential with a first-order hold: the input is linear between samples)
is then exact for *any* speed profile — the same discretisation the science core uses at constant
speed, so at constant speed the two agree to rounding.

The recursion ``x[k+1] = Φ x[k] + Γ0 u[k] + Γ1 u[k+1]`` runs in modal form (Φ = V Λ V⁻¹): one
complex first-order ``lfilter`` per mode over a (buses × samples) block, with each mode's state
carried from block to block — so a bus's response is continuous across blocks and across segment
and section boundaries (never restarted), and many buses cost one C call per mode.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm
from scipy.signal import lfilter

from pipeline.science.quarter_bus import QuarterBusParams


def _discretise_foh(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Φ, Γ0, Γ1 of the exact first-order-hold discretisation (Van Loan: one augmented expm)."""
    n = a.shape[0]
    m = np.zeros((n + 2, n + 2))
    m[:n, :n] = a
    m[:n, n] = b
    m[n, n + 1] = 1.0 / dt
    e = expm(m * dt)
    phi, p1, p2 = e[:n, :n], e[:n, n], e[:n, n + 1]
    return phi, p1 - p2, p2


class QuarterBusBank:
    """Streaming seat acceleration z̈_p (m/s²) for ``n_buses`` road-input streams at ``fs_hz``.

    Each bus starts at rest on the static equilibrium of its first input sample (that value is
    subtracted from all its later inputs: the model is linear, an offset only matters at t = 0).
    """

    def __init__(self, fs_hz: float, n_buses: int, params: QuarterBusParams | None = None) -> None:
        self.params = params or QuarterBusParams.paper()
        self.fs_hz = float(fs_hz)
        a, b, c = self.params.matrices()
        phi, g0, g1 = _discretise_foh(a, b, 1.0 / self.fs_hz)
        lam, v = np.linalg.eig(phi)
        vinv = np.linalg.inv(v)
        keep = lam.imag > 1e-12
        if keep.sum() * 2 != lam.size:
            raise ValueError("quarter-bus modes are expected to be three under-damped pairs")
        self._lam = lam[keep]
        self._g0 = (vinv @ g0)[keep]
        self._g1 = (vinv @ g1)[keep]
        self._cw = 2.0 * (c @ v)[keep]
        self._zi = np.zeros((self._lam.size, n_buses, 1), complex)
        self._u0: np.ndarray | None = None
        self.n_buses = n_buses

    def process(self, zr: np.ndarray) -> np.ndarray:
        """Road input (n_buses, n) in m → seat acceleration (n_buses, n), state carried to the next call."""
        zr = np.asarray(zr, float)
        if self._u0 is None:
            self._u0 = zr[:, :1].copy()
        u = zr - self._u0
        y = np.zeros(u.shape)
        for i in range(self._lam.size):
            w, self._zi[i] = lfilter([self._g1[i], self._g0[i]], [1.0, -self._lam[i]], u, axis=-1, zi=self._zi[i])
            y += (self._cw[i] * w).real
        return y
