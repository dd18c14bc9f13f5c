"""The profile reconstruction's shared per-segment error, measured on simulated truth.

Most of a reconstruction pass's error is its own (sensor noise, its speed, its bus's own parameter
mismatch) and averages out over a segment's passes. Part of it does not: the band correction
extrapolates the same unobserved wavelengths of the same profile at every pass, the record of every
pass tapers over the same neighbouring road, and a fleet whose buses are drawn around the model
shares the model's mean mismatch. `measure_reconstruction_shared_error` measures that part as
`estimator_error.measure_ratio_shared_error` does for the ratio: ISO 8608 profiles (waviness and
classes drawn, as the realistic city's), the true IRI the golden car run continuously through each
segment, ``passes`` passes per segment, each by its own quarter-bus drawn within ±``tolerance`` of
the model on all seven parameters, at its own speed, with white sensor noise, reconstructed with the
nominal model (`reconstruction.reconstruct_iri`); per segment the mean log residual over its passes;
``shared`` is the **RMS** of that mean across segments (bias included: no calibration removes it),
``per_pass`` the SD of one pass's residual.

`RECONSTRUCTION_SHARED_SE_REL` holds the figures measured with the defaults (docs/estimators.md,
re-measured on an independent draw by tests/pipeline/science/test_recon_error.py).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from busride.pipeline.science import iso8608
from busride.pipeline.science.iri import bin_means, rectified_slope
from busride.pipeline.science.quarter_bus import QuarterBusParams, seat_acceleration_at
from busride.pipeline.science.reconstruction import ReconstructionError, reconstruct_iri

QUARTER_NAMES = ("m_p", "k_p", "c_p", "k2", "c", "mu", "k1")
#: Measured with `measure_reconstruction_shared_error()` defaults: segment length (m) → RMS of the
#: per-segment mean log error over 5 passes (relative). Per pass (SD): 4.6, 3.4, 3.2, 3.0 %; bias of
#: the segment means −0.9, +0.3, +0.1, +0.1 % (50 and 100 m agree within the measurement's ±8 %).
RECONSTRUCTION_SHARED_SE_REL: dict[float, float] = {25.0: 0.033, 50.0: 0.016, 100.0: 0.017, 200.0: 0.013}
MEASURED_WITH = ("80 ISO 8608 segments per length, classes A-C, waviness 1.8-3.0, 5 passes each at 15-50 km/h by "
                 "quarter-buses within ±5 % of the model, 0.02 m/s² noise, 400 Hz, seed 0")
LEAD_M, TRAIL_M, RUN_IN_M = 30.0, 20.0, 40.0


def simulate_segments(length_m: float, *, segments: int = 80, passes: int = 5, class_range: str = "A-C",
                      waviness: tuple[float, float] = (1.8, 3.0), tolerance: float = 0.05,
                      speeds_kmh: tuple[float, float] = (15.0, 50.0), noise_m_s2: float = 0.02, fs_hz: float = 400.0,
                      dx_m: float = 0.05, seed: int | np.random.Generator = 0,
                      model_rel: float = 0.034,
                      buses: int = 0) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """Per simulated segment: (true IRI, the passes' reconstructed IRI, their 1 σ, their bus index)
    — the passes the reconstruction could read. ``model_rel``: the bus-model term of σ the
    estimator is told. ``buses``: 0 — every pass by its own bus; k — the segment's passes shared
    round-robin by k buses (a route's few buses drive all of a segment's passes)."""
    rng = np.random.default_rng(seed)
    lo, hi = iso8608.gd_range(class_range)
    nominal = QuarterBusParams.paper()
    L = float(length_m)
    a = RUN_IN_M + LEAD_M
    length = a + L + TRAIL_M + 5.0
    out = []
    for _ in range(segments):
        gd = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
        elev = iso8608.generate_profile(length, dx_m, gd_n0=gd, waviness=float(rng.uniform(*waviness)), seed=rng)
        rs, pos = rectified_slope(elev, dx_m)
        true = 1000.0 * float(bin_means(rs, pos, np.array([a, a + L]))[0][0])
        est, sig, who = [], [], []
        fleet = [replace(nominal, **{k: getattr(nominal, k) * rng.uniform(1 - tolerance, 1 + tolerance)
                                     for k in QUARTER_NAMES}) for _ in range(buses)]
        for j in range(passes):
            bus = fleet[j % buses] if buses else replace(
                nominal, **{k: getattr(nominal, k) * rng.uniform(1 - tolerance, 1 + tolerance) for k in QUARTER_NAMES})
            v = rng.uniform(*speeds_kmh) / 3.6
            x = v * np.arange(int((length - 1.0) / v * fs_hz)) / fs_hz
            acc = seat_acceleration_at(elev, dx_m, x, fs_hz, bus) + rng.normal(0.0, noise_m_s2, x.size)
            sel = (x >= a - LEAD_M) & (x <= a + L + TRAIL_M)
            try:
                r = reconstruct_iri(acc[sel], fs_hz, v, a, a + L, x0_m=float(x[sel][0]), noise_m_s2=noise_m_s2,
                                    model_rel=model_rel)
            except ReconstructionError:
                continue
            est.append(r.iri_m_per_km)
            sig.append(r.sigma_m_per_km)
            who.append(j % buses if buses else j)
        if est:
            out.append((true, np.array(est), np.array(sig), np.array(who)))
    return out


def measure_reconstruction_shared_error(lengths_m: Sequence[float] = (25.0, 50.0, 100.0, 200.0), *, seed: int = 0,
                                        **kw) -> dict[float, dict[str, float]]:
    """Per segment length: ``shared`` (RMS over segments of the mean log residual of its passes),
    ``bias`` (their mean), ``per_pass`` (SD of one pass's log residual), ``segments`` measured;
    ``kw``: `simulate_segments`'s options."""
    rng = np.random.default_rng(seed)
    out: dict[float, dict[str, float]] = {}
    for L in lengths_m:
        segs = simulate_segments(L, seed=rng, **kw)
        m = np.array([np.mean(np.log(e / t)) for t, e, _, _ in segs])
        per_pass = np.concatenate([np.log(e / t) for t, e, _, _ in segs])
        out[float(L)] = {"shared": float(np.sqrt(np.mean(m ** 2))), "bias": float(m.mean()),
                         "per_pass": float(np.std(per_pass, ddof=1)), "segments": float(m.size)}
    return out


def reconstruction_shared_rel(length_m: float | None) -> float:
    """The measured shared error for a segment of ``length_m`` (log-log in length, clamped; None
    or not finite/positive: the 100 m figure)."""
    ks = sorted(RECONSTRUCTION_SHARED_SE_REL)
    xs, ys = np.log(np.array(ks)), np.log(np.array([RECONSTRUCTION_SHARED_SE_REL[k] for k in ks]))
    L = 100.0 if length_m is None or not np.isfinite(length_m) or length_m <= 0 else float(length_m)
    return float(np.exp(np.interp(np.log(L), xs, ys)))
