"""The ratio estimator's shared per-segment error, measured on simulated truth.

IRI = BRI / b1(v) is exact only on average over a road population. One particular stretch of road
has its own BRI/IRI ratio: how its roughness falls in the bus's wavebands (body and seat modes at
1.5–2 Hz) versus the golden car's. Every pass over that stretch sees the same profile, so this part
of the error is *shared* by all the segment's passes: averaging passes does not shrink it. The
segment interval (`busride.pipeline.passes.aggregate`) adds it to the passes' spread.

`measure_ratio_shared_error` measures it with a perfect calibration (b1 fitted per speed on the very
population it is applied to), so the figure holds only the estimator's own error: generate ISO 8608
profiles, golden-car IRI and quarter-bus BRI per interval of length L at several speeds, the
residual log(BRI / b1(v) / IRI) per interval and speed, its mean over the speeds (a segment is
driven at mixed speeds), and the standard deviation of that mean across intervals.

`RATIO_SHARED_SE_REL` holds the figures measured with the defaults (the numbers in
docs/calibration.md, re-measured by tests/pipeline/science/test_estimator_error.py);
`shared_error_rel(length_m)` interpolates them log-log in length (clamped at the ends).
The realistic city's population (w 1.8–3.0, the seat 1 m ahead of the rear axle) measures 13–45 %
higher, below that table's own per-pass σ, so the floor does not bind there (docs/calibration.md
§Segment intervals).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from busride.pipeline.science import iso8608
from busride.pipeline.science.calibration_model import seat_bri_batch
from busride.pipeline.science.iri import interval_edges, iri_intervals
from busride.pipeline.science.quarter_bus import QuarterBusParams

#: Measured with `measure_ratio_shared_error()` defaults (400 profiles, classes A-B, w = 2, speeds
#: 20/30/40/50 km/h, seed 0): segment length (m) → SD of the shared log ratio error (relative).
RATIO_SHARED_SE_REL: dict[float, float] = {25.0: 0.149, 50.0: 0.105, 100.0: 0.070, 200.0: 0.040}
MEASURED_WITH = "400 ISO 8608 profiles, classes A-B, w = 2, speeds 20/30/40/50 km/h, seed 0 (quarter-bus, paper params)"
ESTIMATORS = ("ratio",)


def shared_error_rel(length_m: float | None, estimator: str = "ratio") -> float:
    """The estimator's shared per-segment relative error (1 σ of log IRI) for a segment of
    ``length_m`` (None or not finite/positive: the 100 m figure)."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"no measured shared error for estimator {estimator!r} (known: {', '.join(ESTIMATORS)})")
    xs = np.log(np.array(sorted(RATIO_SHARED_SE_REL)))
    ys = np.log(np.array([RATIO_SHARED_SE_REL[k] for k in sorted(RATIO_SHARED_SE_REL)]))
    L = 100.0 if length_m is None or not np.isfinite(length_m) or length_m <= 0 else float(length_m)
    return float(np.exp(np.interp(np.log(L), xs, ys)))


def measure_ratio_shared_error(lengths_m: Sequence[float] = (25.0, 50.0, 100.0, 200.0), *, profiles: int = 400,
                               profile_length_m: float = 400.0, speeds_kmh: Sequence[float] = (20.0, 30.0, 40.0, 50.0),
                               class_range: str = "A-B", waviness: float = 2.0, seed: int = 0, dx_m: float = 0.05,
                               fs_hz: float = 400.0, params: QuarterBusParams | None = None,
                               waviness_range: tuple[float, float] | None = None, seat_ahead_m: float = 0.0,
                               wheelbase_m: float = 0.0) -> dict[float, dict[str, float]]:
    """Per segment length: ``shared`` (SD across intervals of the speed-averaged log residual),
    ``per_pass`` (SD of one pass's log residual) and ``intervals`` (how many were measured).
    ``waviness_range``: each profile's waviness uniform in it (a city's roads) instead of
    ``waviness``; ``seat_ahead_m`` / ``wheelbase_m``: the bus type's seat position
    (`calibration_model.seat_bri_batch`). The defaults give the stored figures bit for bit."""
    params = params or QuarterBusParams.paper()
    rng = np.random.default_rng(seed)
    lo, hi = iso8608.gd_range(class_range)
    gd = np.exp(rng.uniform(np.log(lo), np.log(hi), size=profiles))
    extra = 0.0 if seat_ahead_m == 0 else float(np.ceil(wheelbase_m / dx_m) + 1) * dx_m   # the front axle's road
    if waviness_range is None:
        elev = iso8608.generate_profile(profile_length_m + extra, dx_m, gd_n0=gd, waviness=waviness, seed=rng,
                                        count=profiles)
    else:
        w = rng.uniform(*waviness_range, size=profiles)
        elev = np.vstack([iso8608.generate_profile(profile_length_m + extra, dx_m, gd_n0=g, waviness=float(wi), seed=rng)
                          for g, wi in zip(gd, w)])
    length = (elev.shape[1] - 1) * dx_m - extra
    speeds = np.asarray(speeds_kmh, float) / 3.6
    out: dict[float, dict[str, float]] = {}
    for L in lengths_m:
        edges = interval_edges(length, float(L))
        full = np.diff(edges) >= float(L) - 1e-9
        iri = np.array([[iv.iri_m_per_km for iv in iri_intervals(e, dx_m, float(L)).intervals][:len(edges) - 1]
                        for e in elev])[:, full]
        bri = seat_bri_batch(elev, dx_m, speeds, edges, fs_hz, params, seat_ahead_m,
                             wheelbase_m)[:, :, full]       # (profile, speed, interval)
        r = np.log(bri) - np.log(iri)[:, None, :]
        r = r - r.mean(axis=(0, 2), keepdims=True)          # perfect calibration: b1(v) of this population
        per_segment = r.mean(axis=1).ravel()                 # a segment's passes at mixed speeds
        out[float(L)] = {"shared": float(per_segment.std(ddof=1)), "per_pass": float(r.std(ddof=1)),
                         "intervals": float(per_segment.size)}
    return out
