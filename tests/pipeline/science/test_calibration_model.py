"""The model table for a bus type's seat position, checked against the simulator's half-bus (an
independent model and integrator, edge/sim/halfbus.py) and on a generated realistic fleet."""

from __future__ import annotations

import numpy as np
import pytest

from busride.edge.sim.halfbus import HalfBusBank, HalfBusParams, draw_bus, envelope
from busride.pipeline.science.calibration_model import derive_model_table, seat_bri_batch
from busride.pipeline.science.iri import bin_means, iri_intervals
from busride.pipeline.science.iso8608 import generate_profile
from busride.pipeline.science.quarter_bus import QuarterBusParams, bri_batch
from busride.pipeline.science.wk import weight

DX, FS = 0.05, 400.0
EDGES = np.array([100.0, 200.0, 300.0])


def _half_bri(elev: np.ndarray, v: float, bus: HalfBusParams, fs: float = FS, noise: float = 0.0,
              seed: int = 0) -> np.ndarray:
    """BRI per interval of EDGES from the simulator's half-bus, rear axle at the bus's chainage."""
    x = v * np.arange(int((EDGES[-1] + 20.0) / v * fs)) / fs
    zf = envelope(elev, DX, bus.tyre_base_m, x + bus.wheelbase_m)
    zr = envelope(elev, DX, bus.tyre_base_m, x)
    acc = HalfBusBank(fs, [bus]).process(zf[None], zr[None])[0]
    acc = acc + np.random.default_rng(seed).normal(0.0, noise, acc.size)
    ms, _ = bin_means(weight(acc, fs) ** 2, x, EDGES)
    return np.sqrt(ms)


@pytest.fixture(scope="module")
def profiles() -> np.ndarray:
    return generate_profile(400.0, DX, "B", waviness=2.0, seed=np.random.default_rng(3), count=3)


def test_seat_over_the_axle_is_the_quarter_bus_exactly(profiles):
    q = QuarterBusParams.paper()
    v = np.array([30 / 3.6])
    assert np.array_equal(seat_bri_batch(profiles, DX, v, EDGES, FS, q), bri_batch(profiles, DX, v, EDGES, FS, q))


@pytest.mark.parametrize("kmh", [20.0, 45.0])
def test_seat_ahead_matches_the_independent_half_bus(profiles, kmh):
    """Equal corners and DI = 1: the two-corner model is exact but for how the seat's reaction
    splits between the corners (m_p is 1.25 % of the body): within 1.5 %. The nominal half-bus
    (softer front, DI 0.95): within 3.5 %. The seat taken over the axle is off by > 8 %."""
    q = QuarterBusParams.paper()
    v = kmh / 3.6
    mine = seat_bri_batch(profiles, DX, np.array([v]), EDGES, FS, q, 1.0, 5.9)[:, 0, :]
    over_axle = bri_batch(profiles, DX, np.array([v]), EDGES, FS, q)[:, 0, :]
    equal = HalfBusParams(k2_f=q.k2, c_f=q.c, mu_f=q.mu, k1_f=q.k1, dynamic_index=1.0)
    ref_equal = np.array([_half_bri(e, v, equal) for e in profiles])
    ref_nominal = np.array([_half_bri(e, v, HalfBusParams()) for e in profiles])
    assert np.max(np.abs(ref_equal / mine - 1)) < 0.015
    assert np.max(np.abs(ref_nominal / mine - 1)) < 0.035
    assert np.median(over_axle / ref_nominal) > 1.08


def test_table_defaults_unchanged_and_geometry_recorded():
    base = derive_model_table(profiles=4, length_m=200.0, seed=2, speeds_kmh=(20.0, 40.0))
    again = derive_model_table(profiles=4, length_m=200.0, seed=2, speeds_kmh=(20.0, 40.0), seat_ahead_m=0.0)
    geo = derive_model_table(profiles=4, length_m=200.0, seed=2, speeds_kmh=(20.0, 40.0), seat_ahead_m=1.0,
                             wheelbase_m=5.9)
    assert base.b1 == again.b1 and base.source == again.source
    assert "seat 1 m ahead of the rear axle on a 5.9 m wheelbase" in geo.source
    assert all(g < b for g, b in zip(geo.b1, base.b1))        # the seat between the axles feels less
    for bad in ((1.0, 0.0), (3.0, 5.9), (-1.0, 5.9), (float("nan"), 5.9)):
        with pytest.raises(ValueError, match="seat position"):
            derive_model_table(profiles=2, seat_ahead_m=bad[0], wheelbase_m=bad[1])


def test_ratio_on_a_generated_realistic_fleet():
    """Half-buses each within ±5 % (draw_bus), waviness 1.8–3.0, 100 m segments, 5 passes at 15–60 km/h
    each by another bus, 0.02 m/s² noise; per segment the median pass. Measured (bench/ratio_mismatch.py,
    120 segments): the bus type's table bias ≈ +1 %, the seat-over-axle table ≈ −13 %. Asserted
    with margin on 24 segments: |bias| < 5 % with the bus type's table; < −8 % with the other."""
    nominal = HalfBusParams()
    tables = {geo: derive_model_table(profiles=30, length_m=300.0, class_range="A-B", seed=0,
                                      seat_ahead_m=nominal.seat_ahead_m if geo else 0.0,
                                      wheelbase_m=nominal.wheelbase_m if geo else 0.0) for geo in (True, False)}
    err: dict[bool, list[float]] = {True: [], False: []}
    for i in range(24):
        g = np.random.default_rng([11, i])
        elev = generate_profile(330.0, DX, "AB"[i % 2], waviness=g.uniform(1.8, 3.0), seed=g)
        true = next(iv.iri_m_per_km for iv in iri_intervals(elev, DX, 100.0).intervals if iv.start_m == 100.0)
        rows = []
        for j in range(5):
            v = g.uniform(15.0, 60.0) / 3.6
            bri = _half_bri(elev, v, draw_bus(11, 100 * i + j, 0.05), noise=0.02, seed=100 * i + j)[0]
            rows.append((bri, v * 3.6))
        b, kmh = np.array(rows).T
        for geo, t in tables.items():
            err[geo].append(float(np.median(b / t.b1_at(kmh))) / true - 1)
    assert abs(np.median(err[True])) < 0.05
    assert np.median(err[False]) < -0.08
