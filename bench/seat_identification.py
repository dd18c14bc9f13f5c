"""Can a bus's seat be identified from its own seat signal? A feasibility measurement (issues 14, 15).

docs/estimators.md: a light seat (m_p −5 %) reads the reconstruction ≈ +5 % high, and above ≈ 4 Hz
its effect is a flat gain — the fleet gain absorbs it and an anchor bus passes it on to its group.
What tells the seat from the sensor is the shape of |H| around the seat's resonance (1.9 Hz): −4.5 %
at 1.5 Hz, +8 % at 2.5 Hz. A road's spectrum is smooth in *spatial* frequency, and passes at mixed
speeds move it past that shape at a fixed *temporal* frequency. So, per bus:

1. each pass's seat acceleration → log Welch spectrum on fixed bins in 0.6–8 Hz, minus the tyre
   patch's spatial average (log sinc², known from the speed);
2. the mean over the bus's passes, minus a quadratic in log f (what a smooth road spectrum and a
   sensor gain can contribute), against the same projection of log|H(f)|² of the estimator's
   quarter-bus with m_p scaled by s, on a grid of s: ŝ = the best fit.

The buses are the realistic simulator's half-buses (`edge/sim/halfbus.py`: pitch, two axles, the
seat 1 m ahead of the rear axle — not the model the fit uses), on ISO 8608 class B–C profiles with
waviness uniform 1.8–3.0, speeds uniform 15–60 km/h, 0.02 m/s² sensor noise. Reported per bus:
its true m_p scale, ŝ from n passes, and what ŝ buys: the reconstruction's median IRI error on the
bus's 100 m segments with the nominal quarter-bus and with m_p × ŝ (the golden car on the true
profile as truth).

``--route-roads N``: each bus drives the same N roads over and over (a route); ``--wander F``: the speed
wanders ±F within each pass (a 60 m period); ``--record pass``: the spectrum from only the 150 m the
pipeline keeps of a pass (30 m before to 20 m past the segment) instead of the whole run. docs/estimators.md has the figures and what happened
when the pipeline did this on the realistic demo (not kept).

Run: ``PYTHONPATH=. .venv/bin/python bench/seat_identification.py [--passes 200] [--buses 6]``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
from scipy import signal

from recon_mismatch import DX, FS, LENGTH, NOISE, SEG, golden_iri, half_seat  # bench/: the same profiles, bus and truth

from busride.edge.sim.halfbus import HalfBusParams, draw_bus
from busride.pipeline.science.iso8608 import generate_profile
from busride.pipeline.science.quarter_bus import QuarterBusParams, transfer_function
from busride.pipeline.science.reconstruction import ReconstructionError, reconstruct_iri

FS_SPEC = 25.0                      # the spectrum's rate after decimation (band ≤ 8 Hz)
NPERSEG = 128                       # 5.1 s segments: Δf ≈ 0.2 Hz
F_LO, F_HI = 0.6, 8.0
SEAT_AHEAD_M, WHEELBASE_M = 1.0, 5.9  # the bus type's geometry, as the pipeline's estimator takes it
SCALES = np.round(np.arange(0.85, 1.1501, 0.005), 3)


def road(rng: np.random.Generator) -> np.ndarray:
    return generate_profile(LENGTH, DX, "BC"[int(rng.integers(0, 2))], waviness=rng.uniform(1.8, 3.0), seed=rng)


def one_pass(bus: HalfBusParams, rng: np.random.Generator, elev: np.ndarray | None = None, wander: float = 0.0
             ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """(seat acceleration, positions, mean speed m/s, true IRI of the segment) of one pass, on
    ``elev`` or a new road, at a constant speed or one wandering ±``wander`` (a 60 m period)."""
    speed = rng.uniform(15.0, 60.0) / 3.6
    elev = road(rng) if elev is None else elev
    t = np.arange(int((LENGTH - 10.0) / (speed * (1 + wander)) * FS)) / FS
    v = speed * (1 + wander * np.sin(2 * np.pi * t * speed / 60.0 + rng.uniform(0, 2 * np.pi)))
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / FS)])
    acc = half_seat(elev, x, bus) + rng.normal(0.0, NOISE, x.size)
    return acc, x, speed, golden_iri(elev, *SEG)


def log_spectrum(acc: np.ndarray, speed: float, skip_s: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """(f, log PSD − the known spatial factors: the tyre patch's sinc² and the seat's mix of the two
    axles' roads) on the fixed band bins, from the run-in's end on."""
    a = signal.decimate(acc[int(skip_s * FS):], int(FS / FS_SPEC), ftype="fir", zero_phase=True)
    f, p = signal.welch(a, FS_SPEC, nperseg=NPERSEG)
    band = (f >= F_LO) & (f <= F_HI)
    f, p = f[band], p[band]
    n = f / speed
    tyre = np.sinc(0.304 * n) ** 2
    a = SEAT_AHEAD_M / WHEELBASE_M  # the seat's body point mixes the front axle's road, L ahead (spatial)
    mix = np.abs(1 - a + a * np.exp(2j * np.pi * n * WHEELBASE_M)) ** 2
    return f, np.log(p) - np.log(tyre) - np.log(mix)


def projector(f: np.ndarray) -> np.ndarray:
    """The residual projector after a least-squares quadratic in log f."""
    lf = np.log(f)
    basis = np.stack([np.ones_like(lf), lf, lf ** 2], axis=1)
    q, _ = np.linalg.qr(basis)
    return np.eye(len(f)) - q @ q.T


def identify(mean_log: np.ndarray, f: np.ndarray) -> tuple[float, np.ndarray]:
    """ŝ (m_p scale) and the cost per grid scale."""
    P = projector(f)
    r = P @ mean_log
    nominal = QuarterBusParams.paper()
    cost = np.array([np.sum((r - P @ np.log(np.abs(transfer_function(replace(nominal, m_p=nominal.m_p * s), f)) ** 2)) ** 2)
                     for s in SCALES])
    return float(SCALES[int(np.argmin(cost))]), cost


def iri_error(acc: np.ndarray, x: np.ndarray, speed: float, true: float, params: QuarterBusParams) -> float:
    sel = (x >= SEG[0] - 30) & (x <= SEG[1] + 20)
    v = np.maximum(np.gradient(x[sel]) * FS, 0.3)
    try:
        r = reconstruct_iri(acc[sel], FS, v, SEG[0], SEG[1], params, x0_m=float(x[sel][0]), noise_m_s2=NOISE,
                            seat_ahead_m=SEAT_AHEAD_M, wheelbase_m=WHEELBASE_M)
    except ReconstructionError:
        return float("nan")
    return r.iri_m_per_km / true - 1.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--passes", type=int, default=200, help="passes per bus (default 200)")
    ap.add_argument("--buses", type=int, default=6, help="buses drawn ±5 %% in every parameter (default 6)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--record", choices=("profile", "pass"), default="profile",
                    help="the spectrum from the whole 310 m run (default) or only the pass record the pipeline keeps "
                         "(30 m before to 20 m past the 100 m segment)")
    ap.add_argument("--wander", type=float, default=0.0, metavar="F",
                    help="speed within a pass wandering ±F (a 60 m period; default 0: constant)")
    ap.add_argument("--route-roads", type=int, default=0, metavar="N",
                    help="each bus drives the same N roads over and over (a route) instead of a new road every pass")
    a = ap.parse_args()
    nominal_h = HalfBusParams()
    buses = [("nominal", nominal_h), ("m_p×0.95", replace(nominal_h, m_p=nominal_h.m_p * 0.95)),
             ("m_p×1.05", replace(nominal_h, m_p=nominal_h.m_p * 1.05))]
    buses += [(f"drawn {i}", draw_bus(a.seed, i, 0.05)) for i in range(a.buses)]
    q0 = QuarterBusParams.paper()
    print(f"{a.passes} passes per bus; ŝ from the first 50 / 100 / all; IRI error median (nominal → m_p × ŝ)")
    drawn: list[tuple[float, float, float, float]] = []  # (true m_p scale, ŝ, median error before, after)
    for k, (name, bus) in enumerate(buses):
        rng = np.random.default_rng([a.seed, k])   # (not hash(name): string hashes change from run to run)
        spectra, errs = [], []
        f = None
        route = [road(rng) for _ in range(a.route_roads)]
        for i in range(a.passes):
            acc, x, v, true = one_pass(bus, rng, route[i % len(route)] if route else None, a.wander)
            if a.record == "pass":  # only what the pipeline's pass record holds: 30 m before to 20 m past the segment
                sel = (x >= SEG[0] - 30) & (x <= SEG[1] + 20)
                f, ls = log_spectrum(acc[sel], v, skip_s=0.0)
            else:
                f, ls = log_spectrum(acc, v)
            spectra.append(ls)
            errs.append((acc, x, v, true))
        S = np.array(spectra)
        est = [identify(S[:k].mean(axis=0), f)[0] for k in (50, 100, a.passes) if k <= a.passes]
        s_hat = est[-1]
        e0 = np.array([iri_error(*e, q0) for e in errs[:60]])
        e1 = np.array([iri_error(*e, replace(q0, m_p=q0.m_p * s_hat)) for e in errs[:60]])
        # what a pass that kept only its nominal IRI and one sensitivity (a second reconstruction at
        # m_p × 0.95) gives, linear in ln s: the pipeline's design (docs/estimators.md)
        e95 = np.array([iri_error(*e, replace(q0, m_p=q0.m_p * 0.95)) for e in errs[:60]])
        e_lin = (1 + e0) + (np.log(s_hat) / np.log(0.95)) * (e95 - e0) - 1
        print(f"  {name:10s} m_p scale {bus.m_p / nominal_h.m_p:.3f} (k_p {bus.k_p / nominal_h.k_p:.3f}, "
              f"c_p {bus.c_p / nominal_h.c_p:.3f})  ŝ {' / '.join(f'{s:.3f}' for s in est)}   "
              f"IRI error median {np.nanmedian(e0):+.1%} → {np.nanmedian(e1):+.1%} (linear: {np.nanmedian(e_lin):+.1%}, "
              f"per pass within {np.nanpercentile(np.abs(e_lin - e1), 90):.2%} at p90)")
        if name.startswith("drawn"):
            drawn.append((bus.m_p / nominal_h.m_p, s_hat, float(np.nanmedian(e0)), float(np.nanmedian(e1))))
    if len(drawn) >= 2:
        d = np.array(drawn)
        print(f"drawn buses ({len(d)}): corr(true m_p scale, ŝ) {np.corrcoef(d[:, 0], d[:, 1])[0, 1]:.2f}; "
              f"per-bus median error: mean {d[:, 2].mean():+.1%} → {d[:, 3].mean():+.1%}, "
              f"sd between buses {d[:, 2].std(ddof=1):.1%} → {d[:, 3].std(ddof=1):.1%}, "
              f"worst |·| {np.abs(d[:, 2]).max():.1%} → {np.abs(d[:, 3]).max():.1%}")


if __name__ == "__main__":
    main()
