"""Ride metrics of W_k-weighted seat acceleration: a_wz (BRI), VDV, crest factor, ISO 2631-1 comfort.

Definitions (ISO 2631-1 §6):

* ``a_wz = sqrt(1/T ∫ a_w² dt)`` — the Bus Ride Index when taken over a road interval (m/s²);
* ``VDV = (∫ a_w⁴ dt)^(1/4)`` — vibration dose value (m/s^1.75), which weights shocks more;
* crest factor = max |a_w| / a_wz — ISO 2631-1 says the RMS method is adequate up to 9 and
  recommends VDV beyond (a pothole run);
* the comfort label of ISO 2631-1 Annex C for public transport.

Integrals are sums over samples times dt = 1/fs (rectangle rule, exact for the band-limited
signals the W_k filter outputs at fs ≥ 100 Hz).

The comfort scale in the standard has overlapping bands (0.315–0.63, 0.5–1.0, 0.8–1.6,
1.25–2.5, > 2). A single label needs a rule: we split each overlap at its geometric midpoint
(the scale is logarithmic: the band edges step by ≈ 2 dB), i.e. boundaries 0.315, √(0.5·0.63) =
0.561, √(0.8·1.0) = 0.894, √(1.25·1.6) = 1.414, √(2.0·2.5) = 2.236 m/s². A value exactly on a
boundary takes the upper (less comfortable) label. ``comfort_labels(a)`` returns every label whose
band in the standard contains the value, for callers who prefer to show the overlap.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "RideMetrics", "ride_metrics", "comfort_class", "comfort_class_array", "comfort_labels",
    "COMFORT_LABELS", "COMFORT_BOUNDARIES", "COMFORT_BANDS",
    "prefix_sums", "rms_from_prefix", "vdv_from_prefix",
]

COMFORT_LABELS: tuple[str, ...] = (
    "not uncomfortable",
    "a little uncomfortable",
    "fairly uncomfortable",
    "uncomfortable",
    "very uncomfortable",
    "extremely uncomfortable",
)
# The bands as printed in ISO 2631-1 Annex C (m/s²); they overlap.
COMFORT_BANDS: tuple[tuple[float, float], ...] = (
    (0.0, 0.315), (0.315, 0.63), (0.5, 1.0), (0.8, 1.6), (1.25, 2.5), (2.0, np.inf),
)
# Single-label boundaries: the geometric midpoint of each overlap (see module docstring).
COMFORT_BOUNDARIES: tuple[float, ...] = (
    0.315,
    float(np.sqrt(0.5 * 0.63)),
    float(np.sqrt(0.8 * 1.0)),
    float(np.sqrt(1.25 * 1.6)),
    float(np.sqrt(2.0 * 2.5)),
)


@dataclass(frozen=True)
class RideMetrics:
    """Ride metrics of one window of weighted acceleration."""

    a_wz_m_s2: float      # RMS of a_w (BRI over a road interval)
    vdv_m_s175: float     # vibration dose value, m/s^1.75
    crest_factor: float   # peak |a_w| / RMS (nan if RMS is 0)
    comfort: str          # ISO 2631-1 public-transport label (single-label rule above)
    duration_s: float     # window length n / fs

    def to_dict(self) -> dict:
        return asdict(self)


def comfort_class_array(a_wz: ArrayLike) -> np.ndarray:
    """Vectorised comfort labels (object array of str); NaN gives ''."""
    a = np.asarray(a_wz, dtype=float)
    idx = np.searchsorted(np.asarray(COMFORT_BOUNDARIES), a, side="right")
    out = np.asarray(COMFORT_LABELS, dtype=object)[np.minimum(idx, len(COMFORT_LABELS) - 1)]
    out = np.where(np.isnan(a), "", out)
    return out.astype(object)


def comfort_class(a_wz: float) -> str:
    """ISO 2631-1 comfort label for a weighted RMS acceleration (m/s²); raises on negative/NaN."""
    a = float(a_wz)
    if not np.isfinite(a) or a < 0:
        raise ValueError(f"a_wz must be a finite value >= 0, got {a_wz!r}")
    return str(comfort_class_array(a)[()])


def comfort_labels(a_wz: float) -> list[str]:
    """Every label whose band in ISO 2631-1 contains ``a_wz`` (one or two: the bands overlap)."""
    a = float(a_wz)
    return [lab for lab, (lo, hi) in zip(COMFORT_LABELS, COMFORT_BANDS) if lo <= a <= hi]


def ride_metrics(a_w: np.ndarray, fs: float) -> RideMetrics:
    """a_wz, VDV, crest factor and comfort of ``a_w`` (already W_k-weighted, 1-D, rate ``fs``)."""
    x = np.asarray(a_w, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError("ride_metrics needs a non-empty 1-D array")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"a_w has a non-finite value at sample {int(np.flatnonzero(~np.isfinite(x))[0])}")
    dt = 1.0 / float(fs)
    sq = x * x
    rms = float(np.sqrt(sq.mean()))
    vdv = float((np.sum(sq * sq) * dt) ** 0.25)
    peak = float(np.abs(x).max())
    crest = peak / rms if rms > 0 else float("nan")
    return RideMetrics(rms, vdv, crest, comfort_class(rms), x.size * dt)


# --- many windows at once -------------------------------------------------------------------------

def prefix_sums(a_w: np.ndarray, fs: float, power: int = 2, chunk: int = 1) -> np.ndarray:
    """``P[k] = Σ_{j<k·chunk} a_w[j]**power / fs`` with P[0] = 0 (last axis): a window [i0, i1) is P[i1] − P[i0].

    ``chunk > 1`` keeps the prefix only at every chunk-th sample (the last axis must be a multiple
    of it): a window is then cut to chunk/fs (e.g. 15 samples = 20 ms at 750 Hz, 0.2 m of road at
    40 km/h — far below GPS timing error) and the cost drops from a full-length cumsum to a
    reshape-sum, which is what makes per-block BRI accounting cheap next to the filter itself.
    Pass indices in chunk units and ``fs / chunk`` to ``rms_from_prefix``.

    float64 keeps a day at 750 Hz (≈6.5e7 samples) to ~1e-12 relative in a 100 m window, so no
    compensated summation is needed.
    """
    x = np.asarray(a_w, dtype=float)
    n = x.shape[-1]
    if chunk < 1 or n % chunk:
        raise ValueError(f"prefix_sums: length {n} is not a multiple of chunk {chunk}")
    m = n // chunk
    out = np.empty(x.shape[:-1] + (m + 1,))
    out[..., 0] = 0.0
    body = out[..., 1:]
    if chunk == 1:
        if power == 2:
            np.multiply(x, x, out=body)
        else:
            np.power(x, power, out=body)
    else:
        xc = x.reshape(x.shape[:-1] + (m, chunk))
        if power == 2:
            np.einsum("...k,...k->...", xc, xc, out=body)
        else:
            np.sum(xc**power, axis=-1, out=body)
    body *= 1.0 / float(fs)
    np.cumsum(body, axis=-1, out=body)  # in place: this runs on every block of every bus
    return out


def rms_from_prefix(cumsum_sq: np.ndarray, i0: ArrayLike, i1: ArrayLike, fs: float) -> np.ndarray:
    """RMS over windows [i0, i1) (sample indices, vectorised) from ``prefix_sums(a_w, fs, 2)``; empty → NaN."""
    i0 = np.asarray(i0, dtype=np.int64)
    i1 = np.asarray(i1, dtype=np.int64)
    n = i1 - i0
    p = np.asarray(cumsum_sq)
    safe1 = np.clip(i1, 0, p.shape[-1] - 1)
    safe0 = np.clip(i0, 0, p.shape[-1] - 1)
    energy = p[..., safe1] - p[..., safe0]
    with np.errstate(invalid="ignore", divide="ignore"):
        ms = energy / (n / float(fs))
        out = np.sqrt(np.maximum(ms, 0.0))
    bad = (n <= 0) | (i0 < 0) | (i1 > p.shape[-1] - 1)
    return np.where(bad, np.nan, out)


def vdv_from_prefix(cumsum_4th: np.ndarray, i0: ArrayLike, i1: ArrayLike) -> np.ndarray:
    """VDV over windows [i0, i1) from ``prefix_sums(a_w, fs, 4)``; empty → NaN."""
    i0 = np.asarray(i0, dtype=np.int64)
    i1 = np.asarray(i1, dtype=np.int64)
    p = np.asarray(cumsum_4th)
    safe1 = np.clip(i1, 0, p.shape[-1] - 1)
    safe0 = np.clip(i0, 0, p.shape[-1] - 1)
    out = np.maximum(p[..., safe1] - p[..., safe0], 0.0) ** 0.25
    bad = (i1 <= i0) | (i0 < 0) | (i1 > p.shape[-1] - 1)
    return np.where(bad, np.nan, out)
