"""Which realistic-scenario factor biases the profile-reconstruction IRI? Each factor alone, like for like.

The realistic demo (`busride demo --scenario realistic`) reads the reconstruction IRI ≈ 11 % low with a
90 % interval coverage of ≈ 0.24. This bench drives the *same* ISO 8608 profiles at the *same* speeds
through one factor of the realistic city at a time, reconstructs each 100 m segment with the pipeline's
estimator (`reconstruction.reconstruct_iri`, the nominal quarter-bus inverted, σ with the ±5 % bus
tolerance of `estimators.ReconstructionEstimator`) and compares with the golden car of the same 100 m:

* ``baseline``      the pipeline's own quarter-bus (`quarter_bus.seat_acceleration_at`), waviness 2
* ``halfbus_nom``   the simulator's nominal half-bus (`edge/sim/halfbus.py`: pitch, front axle, seat
                    1 m ahead of the rear axle) — the model-structure mismatch alone
* ``half_decoupled`` the half-bus with DI = 1 and the seat over the rear axle: the rear corner is then
                    exactly the quarter-bus (tests/edge/sim/test_halfbus.py), a control for this bench
* ``half_seat_1m``  DI = 1, the seat 1 m ahead of the rear axle (the nominal seat position) alone
* ``half_DI_0.95``  DI = 0.95 (the nominal pitch inertia), the seat over the rear axle, alone
* ``halfbus_5pct``  half-buses drawn ±5 % (`draw_bus`), as the realistic fleet
* ``halfbus_slow`` as halfbus_5pct at 8–20 km/h (the demo's passes include crawls and stop approaches)
* ``qbus_5pct``     quarter-buses with the seven parameters ±5 % (the mismatch σ is sized for this)
* ``waviness``      quarter-bus, waviness uniform 1.8–3.0
* ``rough_CD``      quarter-bus, class C–D profiles (the 15 % rough sections)
* ``speed_wander``  quarter-bus, speed ±8 % sinusoidal wander (a 60 m period) instead of constant
* ``gain_0.90``     quarter-bus, sensor gain 0.90 (raw, not divided by the bus's gain)
* ``truth_restart`` quarter-bus; the truth is the golden car restarted at the segment start
                    (edge/sim/truth.py did so at each *section* start until issue 14's recon work; its
                    truth is now the continuous run along the bus's road, as the other rows' here)
* ``junction``      quarter-bus; the segment starts a section: the 150 m before it is another, independent
                    class-B section joined continuously (edge/sim/roads.py), the truth restarted at the
                    junction (the former edge/sim/truth.py convention), while the bus's record runs across it
* ``junction_rough`` the same with a class-D section before a class-B one (a rough section's neighbour)
* ``junction_smooth`` a class-A section before a class-C one
* ``realistic``     half-bus ±5 %, waviness 1.8–3.0, wander ±8 % together (gains excluded)
* ``geo_…``         the named row with the estimator inverting the seat's response at its position
                    (``reconstruct_iri(seat_ahead_m=1, wheelbase_m=5.9)``: the nominal geometry)

Per row: passes, bias (median signed error), median and p90 |error| (relative to the true IRI) and
cover90, the share of passes whose ±1.645 σ interval holds the true IRI.

Run: ``.venv/bin/python bench/recon_mismatch.py [--passes 40] [--seed 0]`` (≈ 1 min on a loaded machine).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from busride.edge.sim.halfbus import HalfBusBank, HalfBusParams, draw_bus, envelope
from busride.pipeline.science.estimators import DEFAULT_PARAM_TOLERANCE, MODEL_REL_PER_TOLERANCE
from busride.pipeline.science.iri import bin_means, rectified_slope
from busride.pipeline.science.iso8608 import generate_profile
from busride.pipeline.science.quarter_bus import QuarterBusParams, seat_acceleration_at
from busride.pipeline.science.reconstruction import ReconstructionError, reconstruct_iri

DX = 0.05
FS = 750.0            # the realistic demo's seat rate
NOISE = 0.02          # m/s², the demo's sensor noise
LENGTH = 320.0        # profile: run-in, 30 m lead, the 100 m segment, 20 m trail and the wheelbase
SEG = (150.0, 250.0)
QUARTER_NAMES = ("m_p", "k_p", "c_p", "k2", "c", "mu", "k1")


def golden_iri(elev: np.ndarray, a: float, b: float, restart_at: float | None = None) -> float:
    """Golden-car IRI of [a, b): run from station 0 (continuous), or restarted at ``restart_at``."""
    i0 = 0 if restart_at is None else int(round(restart_at / DX))
    rs, pos = rectified_slope(elev[i0:], DX)
    m, c = bin_means(rs, pos + i0 * DX, np.array([a, b]))
    return float(1000.0 * m[0])


def junction(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Two sections joined as the simulator joins them: each with its linear trend removed end to
    end and starting at 0, so the elevation is continuous at the junction."""
    def flat(e: np.ndarray) -> np.ndarray:
        return e - np.linspace(e[0], e[-1], e.size)
    return np.concatenate([flat(before), flat(after)[1:]])


def positions(speed: float, wander: float, rng: np.random.Generator) -> np.ndarray:
    """x(t) at FS over the whole profile: constant speed, or ±wander sinusoidal (≈ 60 m period)."""
    n = int((LENGTH - 10.0) / speed * FS)
    if wander == 0:
        return speed * np.arange(n) / FS
    phase = rng.uniform(0, 2 * np.pi)
    t = np.arange(n) / FS
    # v(t) = speed·(1 + wander·sin(2π t·speed/60 m + φ)): a 60 m period at the mean speed
    v = speed * (1 + wander * np.sin(2 * np.pi * t * speed / 60.0 + phase))
    return np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / FS)])


def quarter_seat(elev: np.ndarray, x: np.ndarray, params: QuarterBusParams) -> np.ndarray:
    return seat_acceleration_at(elev, DX, x, FS, params)


def half_seat(elev: np.ndarray, x: np.ndarray, params: HalfBusParams) -> np.ndarray:
    """The simulator's half-bus: rear axle at x, front axle a wheelbase ahead, each tyre its envelope."""
    zf = envelope(elev, DX, params.tyre_base_m, x + params.wheelbase_m)
    zr = envelope(elev, DX, params.tyre_base_m, x)
    return HalfBusBank(FS, [params]).process(zf[None], zr[None])[0]


def quarter_draw(rng: np.random.Generator, spread: float) -> QuarterBusParams:
    p = QuarterBusParams.paper()
    return replace(p, **{k: getattr(p, k) * rng.uniform(1 - spread, 1 + spread) for k in QUARTER_NAMES})


FACTORS = {
    # name: (seat model, parameter spread, waviness range, road class, wander, gain, truth restart);
    # "half:k=v,…" overrides nominal half-bus fields (the decomposition rows); optional 8th: speeds, km/h
    "baseline": ("quarter", 0.0, (2.0, 2.0), "B", 0.0, 1.0, False),
    "halfbus_nom": ("half", 0.0, (2.0, 2.0), "B", 0.0, 1.0, False),
    "half_decoupled": ("half:dynamic_index=1,seat_ahead_m=0", 0.0, (2.0, 2.0), "B", 0.0, 1.0, False),
    "half_seat_1m": ("half:dynamic_index=1", 0.0, (2.0, 2.0), "B", 0.0, 1.0, False),
    "half_DI_0.95": ("half:seat_ahead_m=0", 0.0, (2.0, 2.0), "B", 0.0, 1.0, False),
    "halfbus_5pct": ("half", 0.05, (2.0, 2.0), "B", 0.0, 1.0, False),
    "halfbus_slow": ("half", 0.05, (2.0, 2.0), "B", 0.0, 1.0, False, (8.0, 20.0)),
    "qbus_5pct": ("quarter", 0.05, (2.0, 2.0), "B", 0.0, 1.0, False),
    "waviness": ("quarter", 0.0, (1.8, 3.0), "B", 0.0, 1.0, False),
    "rough_CD": ("quarter", 0.0, (2.0, 2.0), "CD", 0.0, 1.0, False),
    "speed_wander": ("quarter", 0.0, (2.0, 2.0), "B", 0.08, 1.0, False),
    "gain_0.90": ("quarter", 0.0, (2.0, 2.0), "B", 0.0, 0.90, False),
    "truth_restart": ("quarter", 0.0, (2.0, 2.0), "B", 0.0, 1.0, True),
    "junction": ("quarter", 0.0, (2.0, 2.0), "B|B", 0.0, 1.0, True),
    "junction_rough": ("quarter", 0.0, (2.0, 2.0), "D|B", 0.0, 1.0, True),
    "junction_smooth": ("quarter", 0.0, (2.0, 2.0), "A|C", 0.0, 1.0, True),
    "realistic": ("half", 0.05, (1.8, 3.0), "B", 0.08, 1.0, False),
}


def passes(name: str, n_pass: int, seed: int, draw=draw_bus) -> np.ndarray:
    """(n, 4): estimate, 1 σ, true IRI, mean speed (km/h) of each reconstructed pass. ``draw``: the
    half-bus of pass i of a drawn (spread > 0) half-bus row, ``draw(seed, i, spread)``."""
    geo = name.startswith("geo_")
    name = name.removeprefix("geo_")
    model, spread, wav, road, wander, gain, restart = FACTORS[name][:7]
    v_lo, v_hi = FACTORS[name][7] if len(FACTORS[name]) > 7 else (20.0, 50.0)
    # the same stream for every factor: pass i has the same profile phases, class draw and speed
    out = []
    model_rel = MODEL_REL_PER_TOLERANCE * DEFAULT_PARAM_TOLERANCE
    for i in range(n_pass):
        g = np.random.default_rng([seed, i])
        speed = g.uniform(v_lo, v_hi) / 3.6
        w = g.uniform(*wav)
        prev, _, road_now = road.rpartition("|")
        cls = road_now if len(road_now) == 1 else road_now[int(g.integers(0, 2))]
        elev = generate_profile(LENGTH, DX, cls, waviness=w, seed=g)
        if prev:   # a junction at the segment start: another section before it (edge/sim/roads.py)
            elev = junction(generate_profile(SEG[0], DX, prev, waviness=w, seed=np.random.default_rng([seed, i, 5])),
                            elev[int(round(SEG[0] / DX)):])
        bus_rng = np.random.default_rng([seed, i, 7])
        x = positions(speed, wander, bus_rng)
        if model == "quarter":
            acc = quarter_seat(elev, x, quarter_draw(bus_rng, spread) if spread else QuarterBusParams.paper())
        else:
            over = dict((k, float(v)) for k, v in (kv.split("=") for kv in model[5:].split(",") if kv))
            acc = half_seat(elev, x, draw(seed, i, spread) if spread else HalfBusParams(**over))
        acc = gain * acc + np.random.default_rng([seed, i, 9]).normal(0, NOISE, acc.size)
        sel = (x >= SEG[0] - 30) & (x <= SEG[1] + 20)
        xs = x[sel]
        v = np.maximum(np.gradient(xs) * FS, 0.3)
        try:
            r = reconstruct_iri(acc[sel], FS, v, SEG[0], SEG[1], x0_m=float(xs[0]), noise_m_s2=NOISE,
                                model_rel=model_rel, seat_ahead_m=1.0 if geo else 0.0, wheelbase_m=5.9 if geo else 0.0)
        except ReconstructionError:
            continue
        true = golden_iri(elev, *SEG, restart_at=SEG[0] if restart else None)
        out.append((r.iri_m_per_km, r.sigma_m_per_km, true, speed * 3.6))
    return np.array(out)


def summary(p: np.ndarray) -> dict:
    e = p[:, 0] / p[:, 2] - 1
    cover = np.abs(p[:, 0] - p[:, 2]) <= 1.645 * p[:, 1]
    return {"passes": e.size, "bias": float(np.median(e)), "med": float(np.median(np.abs(e))),
            "p90": float(np.quantile(np.abs(e), 0.9)), "cover90": float(np.mean(cover))}


def calibrated(test: np.ndarray, cal: np.ndarray) -> None:
    """What a per-bus-type field calibration of the reconstruction would do: on a *disjoint* calibration
    set (other profiles, other buses of the same fleet; reference IRI as a profilometer would give it)
    fit the reconstruction's ratio to the reference, r(v) = a + b·v (v in km/h), and its residual
    scatter; then read the test passes as IRI / r(v), σ widened by the scatter in quadrature."""
    r = cal[:, 0] / cal[:, 2]
    b, a0 = np.polyfit(cal[:, 3], r, 1)
    resid = float(np.std(r - (a0 + b * cal[:, 3]), ddof=2))
    const = float(np.median(r))
    resid_c = float(np.sqrt(np.mean((r - const) ** 2)))
    print(f"\nfield-calibrated scale for the realistic fleet (fitted on {cal.shape[0]} other passes, seed+1): "
          f"r(v) = {a0:.3f} {b:+.4f}·v, residual sd {resid:.3f}; constant r = {const:.3f}, rms {resid_c:.3f}")
    for label, scale, sd in (("realistic raw", np.ones(len(test)), 0.0), ("/ constant r", np.full(len(test), const), resid_c),
                             ("/ r(v)", a0 + b * test[:, 3], resid)):
        p = test.copy()
        p[:, 0] = test[:, 0] / scale
        p[:, 1] = np.hypot(test[:, 1] / scale, p[:, 0] * sd)
        s = summary(p)
        print(f"  {label:13s} {s['passes']:6d} {100 * s['bias']:+7.1f}% {100 * s['med']:8.1f}% {100 * s['p90']:8.1f}% "
              f"{s['cover90']:8.2f}")


def halfbus_gain_ratio(speeds_kmh: tuple[float, ...] = (20, 35, 50)) -> list[tuple[float, float, float]]:
    """|H_half(f, v)| / |H_quarter(f)| over the band that dominates the seat signal (0.8–8 Hz),
    the golden-car-weighted mean in amplitude, per speed: what the half-bus does to the inverse."""
    from busride.pipeline.science.quarter_bus import transfer_function
    f = np.geomspace(0.8, 8.0, 200)
    hq = np.abs(transfer_function(QuarterBusParams.paper(), f))
    out = []
    for v in speeds_kmh:
        hh = np.abs(HalfBusParams().response_at_speed(f, v / 3.6))
        r = hh / hq
        out.append((v, float(np.median(r)), float(np.exp(np.mean(np.log(r))))))
    return out


def road_speed_grid(n_pass: int, seed: int) -> None:
    """Which roads and speeds the bus-model mismatch hits: per waviness (1.85, 2.4, 3.0) and speed band
    (20–30, 45–55 km/h), the estimator's own quarter-bus (``q0``), the nominal half-bus (``hnom``), the half-bus with DI = 1 (``hDI1``), half-buses
    drawn ±5 % (``h5``) — all read with the seat geometry (seat 1 m ahead, 5.9 m wheelbase) — and
    quarter-buses drawn ±5 % (``q5``, read as the plain quarter-bus)."""
    print("\nbus model × waviness × speed (class B, 100 m; half-buses read with the seat geometry):")
    print(f"{'row':20s} {'passes':>6s} {'bias':>8s} {'med|err|':>9s} {'p90|err|':>9s}")
    for w in (1.85, 2.4, 3.0):
        for sp in ((20.0, 30.0), (45.0, 55.0)):
            for tag, model, spread in (("q0", "quarter", 0.0), ("hnom", "half", 0.0), ("hDI1", "half:dynamic_index=1", 0.0),
                                       ("h5", "half", 0.05), ("q5", "quarter", 0.05)):
                name = f"{tag}_w{w}_v{sp[0]:.0f}-{sp[1]:.0f}"
                FACTORS[name] = (model, spread, (w, w), "B", 0.0, 1.0, False, sp)
                s = summary(passes(("geo_" if model.startswith("half") else "") + name, n_pass, seed))
                print(f"{name:20s} {s['passes']:6d} {100 * s['bias']:+7.1f}% {100 * s['med']:8.1f}% {100 * s['p90']:8.1f}%")


#: ``--groups``: the half-bus parameters drawn ±5 % one group at a time (the others nominal)
PARAMETER_GROUPS = {"quarter7": set(QUARTER_NAMES), "front4": {"k2_f", "c_f", "mu_f", "k1_f"},
                    "geometry": {"wheelbase_m", "rear_share", "dynamic_index", "seat_ahead_m"},
                    **{name: {name} for name in QUARTER_NAMES}}


def parameter_groups(n_pass: int, seed: int) -> None:
    """Which of a ±5 % half-bus's parameters make its error: each group drawn alone (`draw_bus`'s
    draw, the other parameters nominal), read with the seat geometry, at w 1.85 and 45–55 km/h
    (the realistic demo's worst goal segments) and at w 3.0."""
    print("\nhalf-bus parameter groups drawn ±5 % alone (class B, 100 m, seat geometry known):")
    for group, names in PARAMETER_GROUPS.items():
        def one_group(s: int, i: int, spread: float, names: set = names) -> HalfBusParams:
            b = draw_bus(s, i, spread)
            return replace(HalfBusParams(), **{k: getattr(b, k) for k in names})
        for w in (1.85, 3.0):
            name = f"group_{group}_w{w}"
            FACTORS[name] = ("half", 0.05, (w, w), "B", 0.0, 1.0, False, (45.0, 55.0))
            r = summary(passes("geo_" + name, n_pass, seed, draw=one_group))
            print(f"{name:24s} {r['passes']:6d} {100 * r['bias']:+7.1f}% {100 * r['med']:8.1f}% {100 * r['p90']:8.1f}%")
    print("one half-bus with the seat + passenger mass m_p × 0.95 / 1 / 1.05 (45–55 km/h), median error:")
    for w in (1.85, 3.0):
        cells = []
        for fac in (0.95, 1.0, 1.05):
            bus = replace(HalfBusParams(), m_p=HalfBusParams().m_p * fac)
            name = f"m_p_x{fac}_w{w}"
            FACTORS[name] = ("half", 0.05, (w, w), "B", 0.0, 1.0, False, (45.0, 55.0))
            every_pass = lambda s, i, spread, bus=bus: bus   # noqa: E731 — every pass by this one bus
            cells.append(f"× {fac}: {100 * summary(passes('geo_' + name, n_pass, seed, draw=every_pass))['bias']:+.1f} %")
        print(f"  w {w}: " + ", ".join(cells))


def demo_breakdown(out_dir: str) -> None:
    """The same question on a finished realistic demo (read-only): the stored reconstruction IRI of
    every pass over the truth IRI of its segment, raw, divided by the store's fleet gains and by the
    simulator's true gains (truth/buses.csv), per speed and segment length."""
    import csv
    import sqlite3
    from pathlib import Path
    d = Path(out_dir)
    con = sqlite3.connect(f"file:{d / 'segments.sqlite'}?mode=ro", uri=True)
    fleet = dict(con.execute("select bus_id, gain from buses").fetchall())
    true_gain = {r["bus_id"]: float(r["gain"]) for r in csv.DictReader(open(d / "truth" / "buses.csv"))}
    seg = {r["segment_id"]: (float(r["iri_m_per_km"]), float(r["length_m"]), float(r["chainage_from_m"]),
                             float(r["waviness"] or "nan"))
           for r in csv.DictReader(open(d / "truth" / "segments.csv")) if r["iri_m_per_km"]}
    rows = [(b, s, v, sp) for b, s, v, sp in con.execute(
        "select bus_id, segment_id, iri_reconstruction_m_per_km, speed_kmh from passes "
        "where iri_reconstruction_m_per_km is not null") if s in seg and v == v]
    print(f"\ndemo {out_dir}: {len(rows)} passes; per-segment median (≥ 3 passes) over the true IRI:")
    for label, gain in (("raw", lambda b: 1.0), ("/ store fleet gain", lambda b: fleet.get(b, 1.0)),
                        ("/ true gain", lambda b: true_gain[b])):
        per: dict[str, list[float]] = {}
        for b, s, v, _ in rows:
            per.setdefault(s, []).append(v / gain(b))
        e = np.array([np.median(x) / seg[s][0] - 1 for s, x in per.items() if len(x) >= 3])
        print(f"  {label:20s} {e.size:4d} segments  bias {100 * np.median(e):+6.1f}%  median|err| "
              f"{100 * np.median(np.abs(e)):5.1f}%")
    r = np.array([(v / true_gain[b] / seg[s][0], sp, seg[s][1], seg[s][2]) for b, s, v, sp in rows])
    print("  per pass, / true gain, median reconstruction / truth:")
    for label, m in (("speed < 15 km/h", r[:, 1] < 15), ("speed 15–35 km/h", (r[:, 1] >= 15) & (r[:, 1] < 35)),
                     ("speed ≥ 35 km/h", r[:, 1] >= 35), ("segment < 40 m", r[:, 2] < 40),
                     ("segment ≥ 80 m", r[:, 2] >= 80), ("segment starts its section", r[:, 3] == 0),
                     ("segment inside its section", r[:, 3] > 0)):
        print(f"    {label:28s} {int(m.sum()):5d} passes  {np.median(r[m, 0]):.3f}")
    # the same question as road_speed_grid, on the demo: segments ≥ 80 m, each pass / its bus's fleet gain
    g = np.array([(v / fleet.get(b, 1.0) / seg[s][0], sp, seg[s][3]) for b, s, v, sp in rows if seg[s][1] >= 80])
    print("  per pass on segments ≥ 80 m, / store fleet gain, median reconstruction / truth by waviness × speed:")
    for w_lo, w_hi in ((1.8, 2.1), (2.1, 2.4), (2.4, 2.7), (2.7, 3.1)):
        for v_lo, v_hi in ((0.0, 35.0), (40.0, 90.0)):
            m = (g[:, 2] >= w_lo) & (g[:, 2] < w_hi) & (g[:, 1] >= v_lo) & (g[:, 1] < v_hi)
            if m.any():
                print(f"    w {w_lo}–{w_hi}, {v_lo:.0f}–{v_hi:.0f} km/h {int(m.sum()):5d} passes  {np.median(g[m, 0]):.3f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--passes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demo", default=None, help="also break down a finished realistic demo's output dir (read-only)")
    ap.add_argument("--only", nargs="*", default=None, help="factor names (default: all)")
    ap.add_argument("--grid", action="store_true", help="also the bus model × waviness × speed grid (road_speed_grid)")
    ap.add_argument("--groups", action="store_true", help="also the half-bus parameter groups drawn alone (parameter_groups)")
    a = ap.parse_args()
    names = a.only or [*FACTORS, "geo_halfbus_nom", "geo_halfbus_5pct", "geo_realistic"]
    print(f"{a.passes} passes per factor (same profiles and speeds, 20–50 km/h unless named), segment 100 m, fs {FS:g} Hz, "
          f"noise {NOISE} m/s²")
    rows = {}
    print(f"{'factor':15s} {'passes':>6s} {'bias':>8s} {'med|err|':>9s} {'p90|err|':>9s} {'cover90':>8s}")
    for nm in names:
        rows[nm] = passes(nm, a.passes, a.seed)
        s = summary(rows[nm])
        print(f"{nm:15s} {s['passes']:6d} {100 * s['bias']:+7.1f}% {100 * s['med']:8.1f}% {100 * s['p90']:8.1f}% "
              f"{s['cover90']:8.2f}")
    if "realistic" in rows:
        calibrated(rows["realistic"], passes("realistic", a.passes, a.seed + 1))
    print("\nnominal half-bus seat response over the quarter-bus's, 0.8–8 Hz (median, geometric mean):")
    for v, med, gm in halfbus_gain_ratio():
        print(f"  {v:4.0f} km/h  {med:.3f}  {gm:.3f}")
    if a.grid:
        road_speed_grid(max(a.passes // 2, 8), a.seed + 3)
    if a.groups:
        parameter_groups(max(a.passes // 2, 8), a.seed + 3)
    if a.demo:
        demo_breakdown(a.demo)


if __name__ == "__main__":
    main()
