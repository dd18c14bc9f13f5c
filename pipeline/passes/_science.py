"""Adapter onto the science core (branch `wk`: pipeline.science.wk / calibration / ride_quality).

The pipeline uses the science core's W_k filter, calibration tables and class functions when they
are present. Until that branch is merged this module carries small stand-ins with the *same*
signatures, built straight from SCIENCE.md (W_k from ISO 2631-1 Annex A via a bilinear transform;
Table 8 b1 with linear interpolation, clamped outside 10-80 km/h; Table 9 and LTA thresholds) so
that everything downstream runs and is tested. Once `wk` is merged the real ones win automatically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import signal

try:  # the science core, when merged
    from pipeline.science.wk import WkFilter  # type: ignore[no-redef]
    HAVE_SCIENCE_WK = True
except ImportError:  # pragma: no cover - depends on merge state
    HAVE_SCIENCE_WK = False

try:
    from pipeline.science.calibration import PAPER_TABLE8, CalibrationTable  # type: ignore[no-redef]
    HAVE_SCIENCE_CAL = True
except ImportError:  # pragma: no cover
    HAVE_SCIENCE_CAL = False

try:
    from pipeline.science.ride_quality import lta_class, ride_quality_class  # type: ignore[no-redef]
    HAVE_SCIENCE_RQ = True
except ImportError:  # pragma: no cover
    HAVE_SCIENCE_RQ = False


def _wk_analog() -> tuple[np.ndarray, np.ndarray]:
    """Analogue W_k = H_h·H_l·H_t·H_s (ISO 2631-1 Annex A) as polynomials in s."""
    w = lambda f: 2 * math.pi * f  # noqa: E731
    w1, w2, w3, w4, w5, w6 = w(0.4), w(100.0), w(12.5), w(12.5), w(2.37), w(3.35)
    q1 = q2 = 1 / math.sqrt(2)
    q4, q5, q6 = 0.63, 0.91, 0.91
    b = np.polymul([1, 0, 0], [w2**2])
    a = np.polymul([1, w1 / q1, w1**2], [1, w2 / q2, w2**2])
    b = np.polymul(b, [1 / w3, 1])
    a = np.polymul(a, [1 / w4**2, 1 / (q4 * w4), 1])
    b = np.polymul(b, np.array([1 / w5**2, 1 / (q5 * w5), 1]) * (w5 / w6) ** 2)
    a = np.polymul(a, [1 / w6**2, 1 / (q6 * w6), 1])
    return b, a


if not HAVE_SCIENCE_WK:

    class WkFilter:  # type: ignore[no-redef]
        """Stand-in for pipeline.science.wk.WkFilter: streaming W_k over n_streams at once."""

        def __init__(self, fs: float, n_streams: int = 1) -> None:
            b, a = _wk_analog()
            z, p, k = signal.tf2zpk(b, a)
            zd, pd, kd = signal.bilinear_zpk(z, p, k, fs)
            self._sos = signal.zpk2sos(zd, pd, kd)
            self.fs = float(fs)
            self.n_streams = int(n_streams)
            self._zi = np.zeros((self._sos.shape[0], self.n_streams, 2))
            # 0.4 Hz high-pass dominates the transient: ~5 time constants of its decay.
            self.settle_s = 5.0

        def process(self, x: np.ndarray) -> np.ndarray:
            x = np.asarray(x, dtype=float)
            one = x.ndim == 1
            x2 = x[None, :] if one else x
            y, self._zi = signal.sosfilt(self._sos, x2, axis=-1, zi=self._zi)
            return y[0] if one else y

        def reset(self, streams: Any = None) -> None:
            if streams is None:
                self._zi[:] = 0.0
            else:
                self._zi[:, streams, :] = 0.0


if not HAVE_SCIENCE_CAL:

    @dataclass
    class CalibrationTable:  # type: ignore[no-redef]
        """Stand-in: BRI = b1(v)·IRI per speed bin (SCIENCE.md §5). b1 linear between bins, clamped
        to the end bins outside (the pass is flagged speed_out_of_range there anyway)."""

        speeds_kmh: list[float]
        b1: list[float]
        r2: list[float]
        b2: list[float] | None = None
        source: str = "paper-table8"
        bus_type: str = "default"

        def b1_at(self, speed_kmh: Any) -> np.ndarray:
            return np.interp(np.asarray(speed_kmh, float), self.speeds_kmh, self.b1)

        def iri_from_bri(self, bri: Any, speed_kmh: Any) -> tuple[np.ndarray, np.ndarray]:
            b1 = self.b1_at(speed_kmh)
            r2 = np.interp(np.asarray(speed_kmh, float), self.speeds_kmh, self.r2)
            iri = np.asarray(bri, float) / b1
            return iri, iri * np.sqrt(np.clip(1 - r2, 0, 1))

    PAPER_TABLE8 = CalibrationTable(
        speeds_kmh=[10, 20, 30, 40, 50, 60, 70, 80],
        b1=[0.04, 0.08, 0.11, 0.14, 0.17, 0.19, 0.22, 0.26],
        r2=[0.73, 0.79, 0.82, 0.82, 0.81, 0.82, 0.82, 0.80],
    )

if not HAVE_SCIENCE_RQ:

    def ride_quality_class(bri: float) -> str:  # type: ignore[no-redef]
        """Table 9 bands on BRI (0.315 / 0.63 / 0.9 m/s²): equals the IRI thresholds at the pass
        speed, IRI_threshold(v) = BRI_threshold / b1(v)."""
        if not math.isfinite(bri):
            return ""
        return "very good" if bri < 0.315 else "good-fair" if bri < 0.63 else "mediocre" if bri < 0.9 else "poor"

    def lta_class(iri: float) -> str:  # type: ignore[no-redef]
        if not math.isfinite(iri):
            return ""
        return "good" if iri < 2.5 else "average" if iri < 3.5 else "marginal" if iri < 4.5 else "poor" if iri < 6.0 else "bad"


def wk_weight(x: np.ndarray, fs: float) -> np.ndarray:
    """One-shot W_k weighting (zero initial state) of one series: the reference the tests use."""
    return WkFilter(fs, 1).process(np.asarray(x, float))


def settle_seconds(filt: Any) -> float:
    return float(getattr(filt, "settle_s", 5.0))


__all__ = ["WkFilter", "CalibrationTable", "PAPER_TABLE8", "ride_quality_class", "lta_class", "wk_weight"]
