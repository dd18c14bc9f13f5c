"""Throughput of the road models, against raw scipy baselines measured in the same run.

* IRI: km of profile per second (25 mm spacing), vs a raw ``lfilter`` of a 4th-order IIR over the
  same number of samples (the least any golden-car implementation has to do).
* Quarter-bus: bus-seconds simulated per CPU-second at 400 Hz — profile smoothing at x = v·t,
  exact 6-state simulation and the W_k weighting for BRI — for 1 bus and for a batch of buses,
  vs raw ``lfilter`` (6th order) + ``sosfilt`` (W_k, 4 sections) over the same samples.

* Profile reconstruction: ms of CPU per pass (`reconstruction.reconstruct_iri`, a 150 m record at
  9 m/s and 750 Hz — 12 500 samples, the seat 1 m ahead on 5.9 m), vs a raw ``rfft`` + ``irfft`` of
  the same record (the least a deconvolution does).

Run: ``PYTHONPATH=. python bench/bench_science.py [--km 20] [--buses 64]`` (short by default).
``--transient`` instead measures the start-up transient policy (docs/science.md): BRI of a 100 m
piece simulated alone (at rest / with the run-in) against the same 100 m inside a longer run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.signal import lfilter, sosfilt

from busride.pipeline.science.iri import iri_intervals
from busride.pipeline.science.iso8608 import generate_profile
from busride.pipeline.science.quarter_bus import bri_batch
from busride.pipeline.science.wk import wk_sos


def _best(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return max(best, 1e-9)


def transient_study(n_profiles: int = 48) -> None:
    dx = 0.025
    h = generate_profile(400.0, dx, gd_n0=np.full(n_profiles, 64e-6), seed=5, count=n_profiles)
    piece = h[:, int(200 / dx):int(300 / dx) + 1]
    print(f"{n_profiles} class-B profiles; BRI error of the 200-300 m piece simulated alone vs inside 0-400 m")
    for v_kmh in (20, 40, 60, 80):
        v = v_kmh / 3.6
        truth = bri_batch(h, dx, v, np.array([0.0, 200.0, 300.0]), run_in_s=8.0)[:, 0, 1]
        out = []
        for name, run_in in (("at rest", 0.0), ("run-in 4 s", 4.0)):
            e = bri_batch(piece, dx, v, np.array([0.0, 100.0]), run_in_s=run_in)[:, 0, 0] / truth - 1
            out.append(f"{name}: mean {100 * e.mean():+.1f} ± {100 * e.std() / np.sqrt(e.size):.1f} %, "
                       f"RMS {100 * np.sqrt(np.mean(e ** 2)):.1f} %")
        print(f"  {v_kmh} km/h  " + ";  ".join(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--km", type=float, default=20.0, help="profile length for the IRI benchmark (default 20 km)")
    ap.add_argument("--buses", type=int, default=64, help="batch size for the quarter-bus batch run (default 64)")
    ap.add_argument("--length", type=float, default=500.0, help="profile length per bus in m (default 500)")
    ap.add_argument("--speed-kmh", type=float, default=40.0)
    ap.add_argument("--transient", action="store_true", help="measure the start-up transient policy instead")
    args = ap.parse_args()
    if args.transient:
        transient_study()
        return
    dx, fs = 0.025, 400.0

    elev = generate_profile(args.km * 1000, dx, "B", seed=1)
    t_iri = _best(lambda: iri_intervals(elev, dx))
    b, a = np.poly(np.full(4, 0.999)), np.poly(np.full(4, 0.99))
    t_raw = _best(lambda: lfilter(b[:1], a, elev))
    print(f"IRI: {args.km / t_iri:,.0f} km of profile per CPU-second ({elev.size:,} samples at {dx} m); "
          f"raw 4th-order lfilter on the same samples: {args.km / t_raw:,.0f} km/s; ratio {t_raw / t_iri:.2f}")

    v = args.speed_kmh / 3.6
    edges = np.array([0.0, 100.0, 200.0, 300.0, 400.0, args.length])
    sos = wk_sos(fs)
    b6, a6 = np.poly(np.full(6, 0.999)), np.poly(np.full(6, 0.99))
    for n_bus in (1, args.buses):
        profs = generate_profile(args.length, dx, gd_n0=np.full(n_bus, 64e-6), seed=2, count=n_bus)
        bri_batch(profs[:1], dx, v, edges, fs)          # warm the W_k design and discretisation caches
        t_sim = _best(lambda profs=profs: bri_batch(profs, dx, v, edges, fs), repeat=2)
        n_t = int(args.length / v * fs) + 1
        raw_in = np.random.default_rng(0).normal(size=(n_bus, n_t))
        t_raw = _best(lambda raw_in=raw_in: sosfilt(sos, lfilter(b6[:1], a6, raw_in, axis=-1), axis=-1), repeat=2)
        bus_s = n_bus * args.length / v
        print(f"quarter-bus + W_k BRI, {n_bus} bus(es) at {args.speed_kmh:g} km/h, {fs:g} Hz: "
              f"{bus_s / t_sim:,.0f} bus-s per CPU-s (goal ≥ 1,000); raw lfilter(6)+sosfilt(W_k) on the same "
              f"samples: {bus_s / t_raw:,.0f} bus-s/s; ratio {t_raw / t_sim:.2f}")

    reconstruction_timing()


def reconstruction_timing(n_runs: int = 50) -> None:
    from busride.pipeline.science.quarter_bus import QuarterBusParams, seat_acceleration_at
    from busride.pipeline.science.reconstruction import reconstruct_iri

    rng = np.random.default_rng(0)
    dx, fs, v = 0.05, 750.0, 9.0
    elev = generate_profile(260.0, dx, gd_n0=64e-6, waviness=2.0, seed=rng)
    x = v * np.arange(int(250.0 / v * fs)) / fs
    acc = seat_acceleration_at(elev, dx, x, fs, QuarterBusParams.paper()) + rng.normal(0, 0.02, x.size)
    sel = (x >= 40.0) & (x <= 190.0)
    rec, x0 = acc[sel], float(x[sel][0])

    def one() -> None:
        reconstruct_iri(rec, fs, v, 70.0, 170.0, x0_m=x0, noise_m_s2=0.02, seat_ahead_m=1.0, wheelbase_m=5.9)

    one()   # warm the caches (the golden car's poles, the band correction's quadrature)
    t = _best(lambda: [one() for _ in range(n_runs)]) / n_runs
    t_raw = _best(lambda: [np.fft.irfft(np.fft.rfft(rec), n=rec.size) for _ in range(n_runs)]) / n_runs
    print(f"profile reconstruction, one pass ({rec.size:,}-sample record at {fs:g} Hz): {1e3 * t:.2f} ms of CPU; "
          f"raw rfft + irfft of the same record: {1e3 * t_raw:.3f} ms; ratio {t_raw / t:.3f}")


if __name__ == "__main__":
    main()
