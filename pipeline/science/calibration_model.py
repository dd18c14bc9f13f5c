"""A BRI→IRI table derived from the models: quarter-bus BRI vs golden-car IRI over a generated
ISO 8608 profile population, fitted per speed bin (`busride calibrate` without --survey).

Seat position (``seat_ahead_m``, ``wheelbase_m``; 0/0, the default: the seat over the rear axle,
the quarter-bus as is, the table unchanged). A seat a distance d ahead of the rear axle on a
wheelbase L rides (1 − a) × the rear corner + a × the front corner, a = d / L, and the front corner
reads the road L ahead: its seat signal is (1 − a)·z̈_q(x) + a·z̈_q(x + L), the time-domain form of
H = H_q·(1 − a + a·e^{j2πfL/v}) that the reconstruction inverts (`reconstruction._seat_transfer`;
docs/estimators.md "Model mismatch"). Both corners are simulated exactly over the same profile,
the BRI is taken while the rear axle (the bus's chainage) is in the interval. The table is then the
bus type's own: the same two numbers as the estimator's `[pipeline] seat_ahead_m / wheelbase_m`.

Why it is not the paper's Table 8: see docs/calibration.md (b1 depends on the profiles' waviness,
not on their roughness class; field roads carry defects and non-power-law spectra).
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from busride.pipeline.science import iso8608
from busride.pipeline.science.calibration import CalibrationTable, fit_table
from busride.pipeline.science.iri import bin_means, interval_edges, iri_intervals
from busride.pipeline.science.quarter_bus import (DEFAULT_RUN_IN_S, QuarterBusParams, _simulate_positions, _weighted,
                                                  bri_batch)
from busride.pipeline.science.reconstruction import SEAT_MAX_SHARE   # one limit for the table and the inverse

DEFAULT_SPEEDS_KMH = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)


def check_seat(seat_ahead_m: float, wheelbase_m: float) -> None:
    """ValueError unless 0 ≤ seat_ahead_m ≤ 0.4 × wheelbase_m (0/0: over the rear axle)."""
    if not (np.isfinite(seat_ahead_m) and np.isfinite(wheelbase_m) and wheelbase_m >= 0
            and (0 <= seat_ahead_m <= SEAT_MAX_SHARE * wheelbase_m if wheelbase_m > 0 else seat_ahead_m == 0)):
        raise ValueError(f"seat position: 0 … {SEAT_MAX_SHARE:g} × the wheelbase ahead of the rear axle, got "
                         f"{seat_ahead_m} m on a wheelbase of {wheelbase_m} m")


def seat_bri_batch(elev_m: np.ndarray, dx_m: float, speeds_mps: np.ndarray, edges_m: np.ndarray, fs_hz: float,
                   params: QuarterBusParams, seat_ahead_m: float = 0.0, wheelbase_m: float = 0.0) -> np.ndarray:
    """BRI (n_profiles, n_speeds, n_intervals) of a seat ``seat_ahead_m`` ahead of the rear axle,
    the rear axle at the interval (module docstring); ``quarter_bus.bri_batch`` itself for a seat over
    the rear axle. The profiles must reach ``wheelbase_m`` past the last edge (the front axle)."""
    check_seat(seat_ahead_m, wheelbase_m)
    if seat_ahead_m == 0:
        return bri_batch(elev_m, dx_m, speeds_mps, edges_m, fs_hz, params)
    elev = np.atleast_2d(np.asarray(elev_m, float))
    edges = np.asarray(edges_m, float)
    if edges[-1] + wheelbase_m > (elev.shape[1] - 1) * dx_m + 1e-9:
        raise ValueError(f"profile of {(elev.shape[1] - 1) * dx_m:g} m: the front axle needs {wheelbase_m:g} m past "
                         f"the last edge ({edges[-1]:g} m)")
    a = seat_ahead_m / wheelbase_m
    speeds = np.atleast_1d(np.asarray(speeds_mps, float))
    out = np.empty((elev.shape[0], speeds.size, len(edges) - 1))
    for j, v in enumerate(speeds):
        x = float(v) * np.arange(int(np.floor(edges[-1] / v * fs_hz + 1e-9)) + 1) / fs_hz
        # both corners with the same run-in (same start speed): the samples line up one for one
        xs, rear, n_lead = _simulate_positions(elev, dx_m, x, fs_hz, params, DEFAULT_RUN_IN_S)
        _, front, _ = _simulate_positions(elev, dx_m, x + wheelbase_m, fs_hz, params, DEFAULT_RUN_IN_S)
        aw = _weighted((1.0 - a) * rear + a * front, fs_hz)[:, n_lead:]
        for i in range(elev.shape[0]):
            ms, _ = bin_means(aw[i] ** 2, xs[n_lead:], edges)
            out[i, j] = np.sqrt(ms)
    return out


def derive_model_table(*, profiles: int = 100, length_m: float = 500.0, class_range: str = "A-C", waviness: float = 2.0,
                       speeds_kmh: Sequence[float] = DEFAULT_SPEEDS_KMH, seed: int = 0, dx_m: float = 0.025,
                       interval_m: float = 100.0, fs_hz: float = 400.0, params: QuarterBusParams | None = None,
                       progress: Callable[[int], None] | None = None, seat_ahead_m: float = 0.0,
                       wheelbase_m: float = 0.0, waviness_range: tuple[float, float] | None = None) -> CalibrationTable:
    """Simulate the quarter-bus over ``profiles`` generated profiles (G_d(n0) log-uniform over the
    class range) at each speed and fit b1 per speed bin through the origin; ``seat_ahead_m`` /
    ``wheelbase_m``: the bus type's seat position (module docstring; 0/0: over the rear axle).
    ``waviness_range``: each profile's waviness uniform in it (the roads' stated range, as their
    class range) instead of ``waviness`` (docs/calibration.md "The model table for a bus type and its
    roads").
    Raises ValueError on bad arguments or too few intervals to fit."""
    params = params or QuarterBusParams.paper()
    check_seat(seat_ahead_m, wheelbase_m)
    speeds = [float(v) for v in speeds_kmh]
    lo, hi = iso8608.gd_range(class_range)
    rng = np.random.default_rng(seed)
    gd = np.exp(rng.uniform(np.log(lo), np.log(hi), size=profiles))     # log-uniform G_d(n0)
    if waviness_range is not None:
        w_lo, w_hi = (float(w) for w in waviness_range)
        if not (np.isfinite(w_lo) and np.isfinite(w_hi) and 0 < w_lo <= w_hi):
            raise ValueError(f"waviness range must be 0 < low ≤ high, got {waviness_range}")
        wav = rng.uniform(w_lo, w_hi, size=profiles)      # drawn only then: the single-w draws stay as they were
    chunk = max(1, min(profiles, 16))
    # a seat ahead of the rear axle: the profile runs on by the wheelbase (+ a sample) for the front axle
    extra = 0.0 if seat_ahead_m == 0 else float(np.ceil(wheelbase_m / dx_m) + 1) * dx_m
    parts = []
    for s in range(0, profiles, chunk):
        if waviness_range is None:
            elev = iso8608.generate_profile(length_m + extra, dx_m, gd_n0=gd[s:s + chunk], waviness=waviness, seed=rng,
                                            count=len(gd[s:s + chunk]))
        else:
            elev = np.vstack([iso8608.generate_profile(length_m + extra, dx_m, gd_n0=float(g), waviness=float(w), seed=rng)
                              for g, w in zip(gd[s:s + chunk], wav[s:s + chunk])])
        length = (elev.shape[1] - 1) * dx_m - extra
        edges = interval_edges(length, interval_m)
        full = np.diff(edges) >= interval_m - 1e-9         # fit on whole intervals only
        iri = np.array([[iv.iri_m_per_km for iv in iri_intervals(e, dx_m, interval_m).intervals][:len(edges) - 1]
                        for e in elev])
        for kmh in speeds:
            bri = seat_bri_batch(elev, dx_m, np.array([kmh / 3.6]), edges, fs_hz, params, seat_ahead_m,
                                 wheelbase_m)[:, 0, :]
            parts.append((np.full(bri[:, full].shape, kmh), bri[:, full], iri[:, full]))
            if progress is not None:
                progress(elev.shape[0])
    v = np.concatenate([b[0].ravel() for b in parts])
    bri = np.concatenate([b[1].ravel() for b in parts])
    iri = np.concatenate([b[2].ravel() for b in parts])
    bin_width = float(min(np.diff(speeds))) if len(speeds) > 1 else 10.0
    try:
        return fit_table(bri, iri, v, speeds, bin_width_kmh=bin_width, interval_m=interval_m,
                         source=(f"busride calibrate: quarter-bus ({params.name}) over {profiles} ISO 8608 profiles, "
                                 f"classes {class_range}, "
                                 + (f"w={waviness:g}" if waviness_range is None else
                                    f"w uniform {waviness_range[0]:g}–{waviness_range[1]:g}")
                                 + f", {length_m:g} m, dx={dx_m:g} m, "
                                 f"seed {seed}, fs={fs_hz:g} Hz"
                                 + (f", seat {seat_ahead_m:g} m ahead of the rear axle on a {wheelbase_m:g} m "
                                    "wheelbase" if seat_ahead_m else "")),
                         bus_type=params.name)
    except ValueError as exc:
        raise ValueError(f"{exc}: {profiles} profile(s) × {int(len(bri) / max(len(speeds), 1))} interval(s) per "
                         f"speed; raise --profiles or --length") from None
