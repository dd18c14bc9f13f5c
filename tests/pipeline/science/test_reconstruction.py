"""The profile-reconstruction estimator against references: the golden car's analytic response to a
sinusoid, and the golden car (ASTM E1926) on the true profile of generated roads, with the
simulating bus mismatched (±3 % on every parameter), sensor noise and mixed speeds — never the
estimator against itself. Run with ``-s`` to print the accuracy table quoted in docs/science.md."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from busride.pipeline.science import iso8608
from busride.pipeline.science.calibration import PAPER_TABLE8
from busride.pipeline.science.iri import iri_intervals, iri_of_sinusoid
from busride.pipeline.science.quarter_bus import QuarterBusParams, seat_acceleration
from busride.pipeline.science.reconstruction import ReconstructionError, reconstruct_iri, ride_estimates

NOMINAL = QuarterBusParams.paper()
FIELDS = ("m_p", "k_p", "c_p", "k2", "c", "mu", "k1")
FS = 200.0
DX = 0.025
SEGMENTS = [(50.0 + 100 * i, 150.0 + 100 * i) for i in range(4)]   # 100 m, each with 30 m before / 20 m after


def _sweep(waviness: float = 2.0, defect: tuple[str, dict] | None = None, *, profiles: int = 8, seed: int = 0,
           mismatch: float = 0.03, noise: float = 0.02, speed_err: float = 0.0) -> dict[str, float]:
    """Five passes per segment, each at a speed drawn from 20–60 km/h by a bus whose seven
    parameters are each drawn within ±mismatch of the estimator's nominal bus; scored against the
    golden car on the true profile."""
    rng = np.random.default_rng(seed)
    five, one, covered = [], [], []
    for _ in range(profiles):
        gd = float(np.exp(rng.uniform(np.log(16e-6), np.log(256e-6))))       # classes A–B–C
        elev = iso8608.generate_profile(480.0, DX, gd_n0=gd, waviness=waviness, seed=rng)
        if defect is not None:
            for a, _b in SEGMENTS:
                elev = iso8608.add_defect(elev, DX, defect[0], a + 50.0, **defect[1])
        res = iri_intervals(elev, DX, 100.0, start_index=int(round(SEGMENTS[0][0] / DX)))
        truth = np.array([iv.iri_m_per_km for iv in res.intervals][: len(SEGMENTS)])
        est = np.empty((5, len(SEGMENTS)))
        sig = np.empty_like(est)
        for k in range(5):
            v = rng.uniform(20.0, 60.0) / 3.6
            bus = replace(NOMINAL, **{f: getattr(NOMINAL, f) * (1 + rng.uniform(-mismatch, mismatch)) for f in FIELDS})
            acc = seat_acceleration(elev, DX, v, FS, bus)
            acc = acc + rng.normal(0.0, noise, acc.size)
            x = v * np.arange(acc.size) / FS
            v_est = v * (1 + speed_err * rng.choice([-1.0, 1.0]))
            for j, (a, b) in enumerate(SEGMENTS):
                s = (x >= a - 30.0) & (x <= b + 20.0)
                r = reconstruct_iri(acc[s], FS, v_est, a, b, NOMINAL, x0_m=float(x[s][0]), noise_m_s2=noise)
                est[k, j], sig[k, j] = r.iri_m_per_km, r.sigma_m_per_km
        five += list(est.mean(axis=0) / truth - 1)
        one += list((est / truth - 1).ravel())
        covered += list((np.abs(est - truth) <= 1.645 * sig).ravel())
    e5, e1 = np.abs(five), np.abs(one)
    return {"segments": len(five), "median": float(np.median(e5)), "p90": float(np.percentile(e5, 90)),
            "max": float(e5.max()), "bias": float(np.mean(five)), "median_1": float(np.median(e1)),
            "p90_1": float(np.percentile(e1, 90)), "coverage_90": float(np.mean(covered))}


def _show(label: str, m: dict[str, float]) -> None:
    print(f"\n{label:<26} {m['segments']:>3} segs  5 passes: median {m['median']:.2%} p90 {m['p90']:.2%} "
          f"max {m['max']:.2%} bias {m['bias']:+.2%} | 1 pass: median {m['median_1']:.2%} p90 {m['p90_1']:.2%} "
          f"| 90 % interval coverage {m['coverage_90']:.2f}")


@pytest.mark.parametrize(("wavelength", "speed_kmh"), [(2.0, 20), (3.0, 30), (5.0, 40), (10.0, 40), (15.0, 60)])
def test_sinusoid_matches_the_golden_cars_analytic_response(wavelength, speed_kmh):
    dx = 0.025
    x = np.arange(0.0, 300.0 + dx / 2, dx)
    amp = 0.005
    v = speed_kmh / 3.6
    acc = seat_acceleration(amp * np.sin(2 * np.pi * x / wavelength), dx, v, 400.0, NOMINAL)
    xs = v * np.arange(acc.size) / 400.0
    s = (xs >= 70.0) & (xs <= 220.0)
    r = reconstruct_iri(acc[s], 400.0, v, 100.0, 200.0, NOMINAL, x0_m=float(xs[s][0]), noise_m_s2=0.0)
    # measured: within 0.2 % (1.0 % for 15 m at 60 km/h, 1.1 Hz, near the band's low edge)
    assert r.iri_m_per_km == pytest.approx(iri_of_sinusoid(amp, wavelength), rel=0.02)
    assert r.band_fraction > 0.99            # a tone inside the band: nothing to extrapolate
    # the reconstruction is the sinusoid itself over the segment (amplitude, not just IRI)
    seg = (r.distance_m >= 100.0) & (r.distance_m < 200.0)
    xd = r.distance_m[seg]
    basis = np.column_stack([np.sin(2 * np.pi * xd / wavelength), np.cos(2 * np.pi * xd / wavelength), np.ones(xd.size)])
    coef, *_ = np.linalg.lstsq(basis, r.elevation_m[seg], rcond=None)
    assert coef[0] == pytest.approx(amp, rel=0.02) and abs(coef[1]) < 0.04 * amp   # amplitude, phase within 2.3°


def test_iso8608_with_mismatch_noise_and_mixed_speeds_meets_the_issue_figures():
    m = _sweep()
    _show("w = 2, ±3 %, 0.02 m/s²", m)
    assert m["segments"] >= 30
    # the issue's goal is median ≤ 2 %, p90 ≤ 6 %; measured 0.91 % / 1.59 % (max 2.3 %)
    assert m["median"] <= 0.02 and m["p90"] <= 0.06
    assert m["median"] <= 0.015 and m["p90"] <= 0.03
    assert abs(m["bias"]) <= 0.01
    # one pass: measured median 1.2 %, p90 4.1 %; the 1.645 σ interval holds the truth 95 % of the time
    assert m["median_1"] <= 0.025 and m["p90_1"] <= 0.06
    assert 0.8 <= m["coverage_90"] <= 0.98


def test_a_one_percent_speed_error_costs_about_one_percent_at_most():
    m = _sweep(speed_err=0.01, seed=1)       # measured median 1.0 %, p90 2.1 %
    _show("w = 2, + 1 % speed error", m)
    assert m["median"] <= 0.015 and m["p90"] <= 0.03


@pytest.mark.parametrize(("label", "waviness", "defect", "median", "p90"), [
    ("waviness 1.8", 1.8, None, 0.015, 0.035),                       # measured 0.78 % / 2.0 %
    ("waviness 3.0", 3.0, None, 0.015, 0.03),                       # measured 0.61 % / 1.5 %
    ("pothole 50 mm × 0.6 m", 2.0, ("pothole", {}), 0.02, 0.04),   # measured 0.84 % / 2.0 %
    ("patch edge 20 mm", 2.0, ("patch_edge", {"height": 0.02}), 0.015, 0.035),  # measured 0.67 % / 1.8 %
])
def test_roads_unlike_w2_stay_bounded(label, waviness, defect, median, p90):
    m = _sweep(waviness, defect, seed=2)
    _show(label, m)
    assert m["median"] <= median and m["p90"] <= p90
    assert 0.75 <= m["coverage_90"] <= 0.99


def test_noise_narrows_the_band_and_widens_the_uncertainty():
    elev = iso8608.generate_profile(300.0, DX, "A", seed=4)           # a smooth road: little signal
    v = 30 / 3.6
    clean = seat_acceleration(elev, DX, v, FS, NOMINAL)
    x = v * np.arange(clean.size) / FS
    s = (x >= 70.0) & (x <= 220.0)
    res = []
    for sigma in (0.005, 0.1):
        acc = clean + np.random.default_rng(0).normal(0.0, sigma, clean.size)
        res.append(reconstruct_iri(acc[s], FS, v, 100.0, 200.0, NOMINAL, x0_m=float(x[s][0]), noise_m_s2=sigma))
    quiet, noisy = res
    assert noisy.band_hz[1] - noisy.band_hz[0] < quiet.band_hz[1] - quiet.band_hz[0]
    assert noisy.sigma_m_per_km / noisy.iri_m_per_km > 1.5 * quiet.sigma_m_per_km / quiet.iri_m_per_km


def test_a_speed_series_equals_the_constant_speed():
    elev = iso8608.generate_profile(300.0, DX, "B", seed=5)
    v = 40 / 3.6
    acc = seat_acceleration(elev, DX, v, FS, NOMINAL)
    x = v * np.arange(acc.size) / FS
    s = (x >= 70.0) & (x <= 220.0)
    a = reconstruct_iri(acc[s], FS, v, 100.0, 200.0, NOMINAL, x0_m=float(x[s][0]))
    b = reconstruct_iri(acc[s], FS, np.full(s.sum(), v), 100.0, 200.0, NOMINAL, x0_m=float(x[s][0]))
    assert b.iri_m_per_km == pytest.approx(a.iri_m_per_km, rel=1e-9)


def test_bad_input_is_one_clear_error():
    acc = np.zeros(4000)
    with pytest.raises(ReconstructionError, match="not inside the record"):
        reconstruct_iri(acc, FS, 10.0, 5.0, 100.0)                     # no 11 m before the segment
    with pytest.raises(ReconstructionError, match="finite"):
        reconstruct_iri(np.full(100, np.nan), FS, 10.0, 20.0, 30.0)
    with pytest.raises(ReconstructionError, match="speed"):
        reconstruct_iri(acc, FS, -1.0, 20.0, 30.0)
    with pytest.raises(ReconstructionError, match="samples"):
        reconstruct_iri(acc, FS, np.ones(10), 20.0, 30.0)
    with pytest.raises(ReconstructionError, match="below the sensor noise"):
        reconstruct_iri(np.random.default_rng(0).normal(0, 1e-4, 4000), FS, 10.0, 20.0, 100.0, noise_m_s2=0.05)
    with pytest.raises(ReconstructionError, match="holds no step"):   # shorter than the 0.05 m grid: no NaN
        reconstruct_iri(np.random.default_rng(0).normal(0, 0.1, 4000), FS, 10.0, 20.001, 20.002)


def test_ratio_estimate_at_a_bin_centre_is_bri_over_the_bins_b1():
    elev = iso8608.generate_profile(300.0, DX, "B", seed=6)
    iri, sigma = ride_estimates(elev, DX, 40 / 3.6, np.array([0.0, 100.0, 200.0, 300.0]), "ratio",
                                fs_hz=FS, noise_m_s2=0.0, table=PAPER_TABLE8)
    from busride.pipeline.science.quarter_bus import ride_intervals
    bri = np.array([r.bri_m_s2 for r in ride_intervals(elev, DX, 40 / 3.6, 100.0, fs_hz=FS)])
    # the same BRI up to the start-up transient of the first interval (the check profile is extended)
    np.testing.assert_allclose(iri[1:], bri[1:] / 0.14, rtol=0.01)
    assert np.all(sigma > 0)


def test_speed_varying_within_the_pass():
    """28–52 km/h within one pass (a 9 s speed cycle): the speed series carries the seat signal
    onto the right positions. Measured |err| ≤ 1.8 % (median 0.9 %) on six class-B roads."""
    from busride.pipeline.science.quarter_bus import seat_acceleration_at
    errs = []
    for seed in range(6):
        elev = iso8608.generate_profile(300.0, DX, "B", seed=seed)
        t = np.arange(int(60 * FS)) / FS
        v = (40 + 12 * np.sin(2 * np.pi * t / 9.0 + seed)) / 3.6
        x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / FS)])
        keep = x <= 299.0
        x, v = x[keep], v[keep]
        acc = seat_acceleration_at(elev, DX, x, FS, NOMINAL) + np.random.default_rng(seed).normal(0, 0.02, x.size)
        s = (x >= 70.0) & (x <= 220.0)
        truth = iri_intervals(elev, DX, 100.0, start_index=int(100 / DX)).intervals[0].iri_m_per_km
        r = reconstruct_iri(acc[s], FS, v[s], 100.0, 200.0, NOMINAL, x0_m=float(x[s][0]))
        errs.append(r.iri_m_per_km / truth - 1)
    assert np.max(np.abs(errs)) <= 0.03 and np.median(np.abs(errs)) <= 0.015


def _half_bus_passes(params, speeds_kmh, seed: int = 3):
    """Passes of the simulator's independent half-bus (edge/sim/halfbus.py: pitch, two axles, the
    seat between them) over class-B roads: (acc, x, elevation) per pass, 750 Hz, 0.02 m/s² noise."""
    from busride.edge.sim.halfbus import HalfBusBank, envelope
    rng = np.random.default_rng(seed)
    fs, out = 750.0, []
    for v_kmh in speeds_kmh:
        elev = iso8608.generate_profile(320.0, DX, "B", seed=rng)
        v = v_kmh / 3.6
        x = v * np.arange(int(300.0 / v * fs)) / fs
        zf = envelope(elev, DX, params.tyre_base_m, x + params.wheelbase_m)
        zr = envelope(elev, DX, params.tyre_base_m, x)
        acc = HalfBusBank(fs, [params]).process(zf[None], zr[None])[0] + rng.normal(0.0, 0.02, x.size)
        out.append((acc, x, elev, v, fs))
    return out


def _errors(passes, **seat) -> np.ndarray:
    e = []
    for acc, x, elev, v, fs in passes:
        s = (x >= 120.0) & (x <= 250.0)
        r = reconstruct_iri(acc[s], fs, v, 150.0, 230.0, NOMINAL, x0_m=float(x[s][0]), **seat)
        truth = iri_intervals(elev, DX, 80.0, start_index=int(round(150.0 / DX))).intervals[0].iri_m_per_km
        e.append(r.iri_m_per_km / truth - 1)
    return np.array(e)


def test_the_seat_position_undoes_the_half_bus_mismatch():
    """A seat 1 m ahead of the rear axle of a 5.9 m wheelbase: the quarter-bus inverse reads ≈ 16 % low
    (docs/estimators.md "Model mismatch"); with the seat's position it is exact for the half-bus with
    decoupled axles and equal corners, and within a few % for the simulator's nominal bus (softer
    front, dynamic index 0.95)."""
    from busride.edge.sim.halfbus import HalfBusParams
    speeds = (20, 30, 40, 50)
    equal = HalfBusParams(dynamic_index=1.0, k2_f=118.12, c_f=11.34, mu_f=0.12, k1_f=355.37)
    seat = {"seat_ahead_m": 1.0, "wheelbase_m": 5.9}
    for params, tol in ((equal, 0.01), (HalfBusParams(), 0.03)):
        p = _half_bus_passes(params, speeds)
        assert np.all(_errors(p) < -0.10)
        assert np.all(np.abs(_errors(p, **seat)) < tol), (params, _errors(p, **seat))


def test_a_seat_near_mid_wheelbase_is_refused():
    acc = np.random.default_rng(0).normal(0, 0.1, 4000)
    with pytest.raises(ReconstructionError, match="seat position"):
        reconstruct_iri(acc, FS, 10.0, 20.0, 100.0, seat_ahead_m=3.0, wheelbase_m=5.9)
    with pytest.raises(ReconstructionError, match="seat position"):
        reconstruct_iri(acc, FS, 10.0, 20.0, 100.0, seat_ahead_m=1.0)


def test_the_seat_position_holds_when_the_speed_varies_within_the_pass():
    """The front axle runs a wheelbase ahead *in space*: a bus slowing from 40 to 5 km/h and pulling
    away again inside the record (a stop at the segment's start), the seat's mix of the two axles is
    undone on the spatial grid, for the equal-corner, decoupled half-bus (the model the geometry
    assumes). Dividing by a time delay L / v̄ at the record's mean speed instead (the former
    estimator) read these four passes +6.6, +3.6, +6.6, +0.2 %; in space −0.4 … +1.2 %."""
    from busride.edge.sim.halfbus import HalfBusBank, HalfBusParams, envelope
    params = HalfBusParams(dynamic_index=1.0, k2_f=118.12, c_f=11.34, mu_f=0.12, k1_f=355.37)
    fs, errs = 750.0, []
    for seed in range(4):
        rng = np.random.default_rng([seed, 21])
        elev = iso8608.generate_profile(320.0, DX, "B", seed=rng)
        t = np.arange(int(60 * fs)) / fs
        v = 11.0 - 9.5 * np.exp(-((t - 7.0) / 3.0) ** 2)            # down to 1.5 m/s at t = 7 s, and away
        x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / fs)])
        keep = x <= 300.0
        x, v = x[keep], v[keep]
        zf = envelope(elev, DX, params.tyre_base_m, x + params.wheelbase_m)
        zr = envelope(elev, DX, params.tyre_base_m, x)
        acc = HalfBusBank(fs, [params]).process(zf[None], zr[None])[0] + rng.normal(0.0, 0.02, x.size)
        s = (x >= 30.0) & (x <= 150.0)
        r = reconstruct_iri(acc[s], fs, v[s], 60.0, 130.0, NOMINAL, x0_m=float(x[s][0]), seat_ahead_m=1.0,
                            wheelbase_m=5.9)
        truth = iri_intervals(elev, DX, 70.0, start_index=int(round(60.0 / DX))).intervals[0].iri_m_per_km
        errs.append(r.iri_m_per_km / truth - 1)
    assert np.max(np.abs(errs)) <= 0.02, errs


def test_the_golden_car_gain_by_its_poles_equals_the_direct_solve():
    """The band correction's golden-car gain (partial fractions over the poles, computed per pass) against
    `iri.golden_car_response`, the per-wavelength 4 × 4 solve that test_iri holds to ASTM E1926."""
    from busride.pipeline.science.iri import BASE_M, golden_car_response
    from busride.pipeline.science.reconstruction import _golden_car_gain

    n = np.geomspace(0.01, 10.0, 400)
    ref = golden_car_response(1.0 / n) * np.abs(np.sinc(BASE_M * n))
    assert _golden_car_gain(n) == pytest.approx(ref, rel=1e-9, abs=1e-13)


@pytest.mark.parametrize("n, nperseg, fs", [(12_500, 2048, 750.0), (3000, 2048, 750.0), (2047, 2047, 750.0),
                                            (2049, 2048, 750.0), (501, 64, 100.0)])
def test_the_usable_bands_spectrum_is_scipys_welch(n: int, nperseg: int, fs: float):
    """The band's Welch spectrum (one strided rfft, a fifth of scipy's time) against
    `scipy.signal.welch` itself: odd and even frame lengths, one frame, a partial last frame."""
    from scipy.signal import welch

    from busride.pipeline.science.reconstruction import _welch

    x = np.random.default_rng(n).standard_normal(n) * 0.3 + 0.1
    f_ref, p_ref = welch(x, fs, nperseg=nperseg)
    f, p = _welch(x, fs, nperseg)
    assert np.array_equal(f, f_ref)
    assert p == pytest.approx(p_ref, rel=1e-12, abs=1e-15 * p_ref.max())
    for f_max in (0.0, 2.0, 15.0, f[-2], f[-1], 1e9):   # the band search's bins only: the same values, bit for bit
        fk, pk = _welch(x, fs, nperseg, f_max=f_max)
        k = fk.size
        assert k == min(f.size, int(np.count_nonzero(f <= f_max)) + 1)
        assert np.array_equal(fk, f[:k]) and np.array_equal(pk, p[:k])


@pytest.mark.parametrize("m, alpha", [(12_500, 0.18), (7_582, 0.7), (2, 1.0), (3, 1.0), (1_001, 1.0), (64, 0.01), (100, 0.0)])
def test_the_record_taper_is_scipys_tukey_bit_for_bit(m: int, alpha: float):
    """The record's taper (scipy's formula without its array-API dispatch) against
    `scipy.signal.windows.tukey`: the same floats, so every reconstruction is unchanged."""
    from scipy.signal.windows import tukey

    from busride.pipeline.science.reconstruction import _tukey

    assert np.array_equal(_tukey(m, alpha), tukey(m, alpha))


def test_the_band_corrections_fit_helpers_are_numpys():
    """The power-law fit's bin edges and straight line against `np.geomspace` and `np.polyfit`."""
    from busride.pipeline.science.reconstruction import _geomspace, _line

    rng = np.random.default_rng(3)
    for _ in range(50):
        a = float(rng.uniform(0.01, 1.0))
        b = a * float(rng.uniform(1.5, 300.0))
        assert _geomspace(a, b, 13) == pytest.approx(np.geomspace(a, b, 13), rel=1e-14)
        x = np.sort(rng.uniform(-4.0, 1.0, int(rng.integers(3, 13))))
        y = float(rng.uniform(-1.5, 0.5)) * x + float(rng.normal()) + rng.normal(0, 0.3, x.size)
        assert _line(x, y) == pytest.approx(tuple(np.polyfit(x, y, 1)), rel=1e-10, abs=1e-12)


def test_the_band_taper_is_one_inside_half_midway_down_each_edge_and_zero_beyond():
    from busride.pipeline.science.reconstruction import _log_taper

    lo, hi, octaves = 0.5, 8.0, 1.0
    f = np.array([0.0, 0.2, 0.25, 0.5 * 2**-0.5, 0.5, 2.0, 8.0, 8.0 * 2**0.5, 16.0, 300.0])
    assert _log_taper(f, lo, hi, octaves) == pytest.approx([0, 0, 0, 0.5, 1, 1, 1, 0.5, 0, 0], abs=1e-12)
