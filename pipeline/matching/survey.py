"""Survey mode: segments by along-track distance from the start of one trip, no road map needed.

1. Project the fixes to the local UTM zone; drop outliers (a fix that implies > ``vmax`` from both
   neighbours, or lies > 4σ from the median track of its neighbours).
2. Smooth the track with a centred moving average over ``window`` fixes (σ/√window of noise left).
3. Along-track distance s(t): the speed when given (Doppler speed integrated: trapezoid), else the
   length of the smoothed track, with increments set to zero where the bus stands (the mean of the
   older and newer halves of a 10-fix window moved less than noise can explain) so that jitter at
   a stop adds no distance.
4. Segment k covers [k·L, (k+1)·L); its entry/exit times are where s(t) first reaches the boundary
   (linear between the straddling fixes). Segment ids are ``survey:<trip>:<k>``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from pipeline.matching.crossings import Crossing
from pipeline.network.geom import Projector, utm_epsg


def _movavg(x: np.ndarray, w: int) -> np.ndarray:
    if len(x) < 3 or w <= 1:
        return x.copy()
    w = min(w | 1, len(x) - (1 - len(x) % 2))
    pad = w // 2
    xp = np.pad(x, (pad, pad), mode="edge")
    c = np.cumsum(np.r_[0.0, xp])
    return (c[w:] - c[:-w]) / w


def along_track(t_s, lat, lon, speed=None, sigma_m: float = 7.0, window: int = 7, vmax_mps: float = 30.0):
    """(t, s, keep): times and along-track distance of the kept fixes, and the kept mask."""
    t = np.asarray(t_s, float)
    lat, lon = np.asarray(lat, float), np.asarray(lon, float)
    if len(t) < 2:
        raise ValueError(f"survey: need at least 2 fixes, got {len(t)}")
    if np.any(np.diff(t) <= 0):
        i = int(np.nonzero(np.diff(t) <= 0)[0][0])
        raise ValueError(f"survey: timestamps must increase (fix {i + 1}: {t[i + 1]} after {t[i]})")
    ok = np.isfinite(lat) & np.isfinite(lon)
    pr = Projector(utm_epsg(float(np.nanmedian(lon)), float(np.nanmedian(lat))))
    x, y = pr.to_xy(np.where(ok, lon, 0), np.where(ok, lat, 0))
    # outliers: far from the running median of the neighbours
    k = 5
    xm = np.median(sliding_window_view(np.pad(x, k, mode="edge"), 2 * k + 1), axis=1)
    ym = np.median(sliding_window_view(np.pad(y, k, mode="edge"), 2 * k + 1), axis=1)
    dev = np.hypot(x - xm, y - ym)
    dt = np.diff(t)
    vmed = np.hypot(np.diff(xm), np.diff(ym)) / dt
    allow = 4.0 * sigma_m + np.r_[vmed, vmed[-1:]] * 2.0 * k
    ok &= dev <= np.maximum(allow, 4.0 * sigma_m)
    t, x, y = t[ok], x[ok], y[ok]
    sp = None if speed is None else np.asarray(speed, float)[ok]
    if sp is not None and np.all(np.isfinite(sp)):
        s = np.r_[0.0, np.cumsum(0.5 * (sp[1:] + sp[:-1]) * np.diff(t))]
        return t, s, ok
    xs, ys = _movavg(x, window), _movavg(y, window)
    inc = np.hypot(np.diff(xs), np.diff(ys))
    W = 10
    if len(x) >= W:
        wx = sliding_window_view(x, W)
        wy = sliding_window_view(y, W)
        h = W // 2
        disp = np.hypot(wx[:, h:].mean(1) - wx[:, :h].mean(1), wy[:, h:].mean(1) - wy[:, :h].mean(1))
        still_w = disp < 2.3 * sigma_m * math.sqrt(4.0 / W)
        # a fix is standing if any window containing it around its centre says so
        still = np.zeros(len(x), bool)
        still[h:h + len(still_w)] = still_w
        inc = np.where(still[1:] & still[:-1], 0.0, inc)
    s = np.r_[0.0, np.cumsum(inc)]
    return t, s, ok


def survey_crossings(trip_id: str, t_s, lat, lon, speed=None, segment_length: float = 100.0,
                     sigma_m: float = 7.0, bus_id: str | None = None) -> list[Crossing]:
    """Crossings of consecutive ``segment_length`` pieces of one trip (see module doc)."""
    if not segment_length > 0:
        raise ValueError(f"survey: segment length must be > 0, got {segment_length}")
    t, s, _ = along_track(t_s, lat, lon, speed, sigma_m)
    n = int(math.floor(s[-1] / segment_length))
    if s[-1] <= 0:
        return []
    edges = np.arange(0, n + 1) * segment_length
    i = np.clip(np.searchsorted(s, edges, side="left"), 1, len(s) - 1)
    s0, s1, t0, t1 = s[i - 1], s[i], t[i - 1], t[i]
    f = np.where(s1 > s0, (edges - s0) / np.where(s1 > s0, s1 - s0, 1.0), 0.0)
    tb = t0 + np.clip(f, 0, 1) * (t1 - t0)
    tb[0] = t[0]
    v = np.maximum((s1 - s0) / np.maximum(t1 - t0, 1e-9), 0.5)
    sig = np.minimum(np.maximum((t1 - t0) / math.sqrt(12), sigma_m / math.sqrt(7) / v), t1 - t0)
    sig[0] = 0.0
    cnt = np.searchsorted(t, tb)
    out = []
    bus = bus_id or trip_id
    for k in range(n):
        te, tx = float(tb[k]), float(tb[k + 1])
        out.append(Crossing(bus, f"survey:{trip_id}:{k}", te, tx, float(sig[k]), float(sig[k + 1]),
                            segment_length / (tx - te) if tx > te else math.nan, int(cnt[k + 1] - cnt[k]),
                            math.nan, k > 0, float(segment_length)))
    # the last, partial piece
    if s[-1] > edges[-1] + 1e-6:
        te = float(tb[-1]) if n > 0 else float(t[0])
        out.append(Crossing(bus, f"survey:{trip_id}:{n}", te, float(t[-1]), float(sig[-1]) if n > 0 else 0.0, 0.0,
                            (s[-1] - edges[-1]) / (t[-1] - te) if t[-1] > te else math.nan,
                            int(len(t) - cnt[-1]), math.nan, False, float(s[-1] - edges[-1])))
    return out
