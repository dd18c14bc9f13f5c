"""Which realistic-scenario factor limits the paper's ratio IRI = BRI / b1(v)? Each factor alone, like for like.

The realistic demo (`busride demo --scenario realistic`) reads the ratio estimator (model table) ≈ 14 %
off per segment, against ≈ 4–7 % in the default city. This bench drives the *same* ISO 8608 segments
at the *same* speeds through one factor of the realistic city at a time: per 100 m segment, ``--passes``
passes (default 5) by different buses at speeds uniform in 15–60 km/h (passes at different speeds are
nearly independent), BRI measured as the pipeline measures it (the pipeline's W_k filter on the seat
acceleration + 0.02 m/s² sensor noise, while the rear axle — the bus's chainage — is on the
segment), IRI per pass through a model table (`calibration_model.derive_model_table`, 60 profiles
classes A–B, w = 2, seed 0 — as the demo derives it), the segment's IRI the median of its passes, and
its error against the golden car of the same 100 m (run from the profile's start).

Tables: ``nominal`` — the quarter-bus with the seat over the axle (the demo's table before this
bench); ``geo`` — the same, the seat 1 m ahead of the rear axle on the 5.9 m wheelbase
(`derive_model_table(seat_ahead_m=1, wheelbase_m=5.9)`: the nominal half-bus's geometry);
``geo_wav`` — as ``geo`` over profiles of waviness uniform 1.8–3.0 (`waviness_range`: the roads'
stated range, as the realistic demo derives its table);
``oracle`` — b1(v) fitted (through the origin, per speed, log-log in v) on the very passes it is
applied to: what remains is the estimator's own limit on that population (a BRI-only estimator
cannot know a segment's waviness or its bus's exact parameters).

Factors (the simulator's half-bus from `edge/sim/halfbus.py`, independent of the pipeline's model):

* ``quarter``       the pipeline's own quarter-bus, w = 2 (the default city)
* ``half_nom``      the nominal half-bus, w = 2 (geometry, pitch, softer front)
* ``half_5pct``     half-buses each drawn ±5 % (`draw_bus`), w = 2
* ``quarter_wav``   the quarter-bus on waviness uniform 1.8–3.0 (ISO 8608 assumes 2)
* ``half_wav``      the nominal half-bus on waviness 1.8–3.0
* ``half_wander``   the nominal half-bus, w = 2, speed ±8 % sinusoidal wander (a 60 m period)
* ``realistic``     half-buses ±5 %, waviness 1.8–3.0, wander ±8 % (sensor gains excluded: the fleet
                    gains' subject, and linear — a 0.9 gain reads 10 % low)

Per row and table: segments, bias (median signed error), median and p90 |error|.

Run: ``.venv/bin/python bench/ratio_mismatch.py [--segments 120] [--passes 5] [--seed 0]``
(≈ 11 min for all factors on a heavily loaded 2-core machine; `--only NAME` for one).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from recon_mismatch import DX, FS, NOISE, golden_iri, half_seat, positions, quarter_seat  # noqa: E402

from busride.edge.sim.halfbus import HalfBusParams, draw_bus  # noqa: E402
from busride.pipeline.science.calibration_model import derive_model_table  # noqa: E402
from busride.pipeline.science.iri import bin_means  # noqa: E402
from busride.pipeline.science.iso8608 import generate_profile  # noqa: E402
from busride.pipeline.science.quarter_bus import QuarterBusParams  # noqa: E402
from busride.pipeline.science.wk import weight  # noqa: E402

LENGTH = 320.0
SEG = (150.0, 250.0)
SPEEDS_KMH = (15.0, 60.0)

# name: (seat model, parameter spread, waviness range, wander)
FACTORS = {
    "quarter": ("quarter", 0.0, (2.0, 2.0), 0.0),
    "half_nom": ("half", 0.0, (2.0, 2.0), 0.0),
    "half_5pct": ("half", 0.05, (2.0, 2.0), 0.0),
    "quarter_wav": ("quarter", 0.0, (1.8, 3.0), 0.0),
    "half_wav": ("half", 0.0, (1.8, 3.0), 0.0),
    "half_wander": ("half", 0.0, (2.0, 2.0), 0.08),
    "realistic": ("half", 0.05, (1.8, 3.0), 0.08),
}


def segment_passes(name: str, n_seg: int, n_pass: int, seed: int) -> np.ndarray:
    """(n_seg, n_pass, 3): BRI (m/s²), mean speed (km/h), true IRI (m/km) of every pass."""
    model, spread, wav, wander = FACTORS[name]
    out = np.empty((n_seg, n_pass, 3))
    for i in range(n_seg):
        g = np.random.default_rng([seed, i])            # the same segment and speeds for every factor
        w = g.uniform(*wav)
        cls = "AB"[int(g.integers(0, 2))]
        elev = generate_profile(LENGTH, DX, cls, waviness=w, seed=g)
        true = golden_iri(elev, *SEG)
        for j in range(n_pass):
            speed = g.uniform(*SPEEDS_KMH) / 3.6
            bus_rng = np.random.default_rng([seed, i, j, 7])
            x = positions(speed, wander, bus_rng)
            if model == "quarter":
                acc = quarter_seat(elev, x, QuarterBusParams.paper())
            else:
                acc = half_seat(elev, x, draw_bus(seed, 1000 * i + j, spread) if spread else HalfBusParams())
            acc = acc + np.random.default_rng([seed, i, j, 9]).normal(0, NOISE, acc.size)
            ms, _ = bin_means(weight(acc, FS) ** 2, x, np.array(SEG))
            sel = (x >= SEG[0]) & (x < SEG[1])
            out[i, j] = (np.sqrt(ms[0]), float(np.mean(np.gradient(x[sel]) * FS)) * 3.6, true)
    return out


def oracle_b1(p: np.ndarray) -> "callable":
    """b1(v) = c·v^k fitted on these very passes (log BRI/IRI against log v, least squares)."""
    r = np.log(p[..., 0] / p[..., 2]).ravel()
    k, c = np.polyfit(np.log(p[..., 1]).ravel(), r, 1)
    return lambda v: np.exp(c) * np.asarray(v) ** k


def score(p: np.ndarray, b1) -> dict:
    iri = p[..., 0] / b1(p[..., 1])
    e = np.median(iri, axis=1) / p[:, 0, 2] - 1
    return {"segments": e.size, "bias": float(np.median(e)), "med": float(np.median(np.abs(e))),
            "p90": float(np.quantile(np.abs(e), 0.9))}


def demo_breakdown(out_dir: str, table_path: str | None = None) -> None:
    """The ratio's error sources on a finished demo (read-only): per segment (≥ 80 m, ≥ 5 usable passes
    with a matching simulator pass, as accuracy.json's goal stratum), the median pass IRI over the true
    IRI with the stored BRI (as mapped), the stored BRI divided by the pass's true sensor gain, and the
    true BRI at the true speed (the oracle); then the oracle's error by the segment's waviness and by
    whether it starts its section (the truth's golden car restarts there, edge/sim/truth.py)."""
    import csv
    import sqlite3

    from busride.app.accuracy import _match
    from busride.pipeline.science.calibration import load_calibration
    d = Path(out_dir)
    table = load_calibration(table_path or str(d / "calibration.json"))
    con = sqlite3.connect(f"file:{d / 'segments.sqlite'}?mode=ro", uri=True)
    seg = {r["segment_id"]: r for r in csv.DictReader(open(d / "truth" / "segments.csv")) if r["iri_m_per_km"]}
    truth: dict = {}
    for r in csv.DictReader(open(d / "truth" / "passes.csv")):
        truth.setdefault((r["bus_id"], r["segment_id"]), []).append({
            "t0": int(r["t_enter_ns"]) / 1e9, "t1": int(r["t_exit_ns"]) / 1e9, "bri": float(r["bri_m_s2"]),
            "speed_kmh": float(r["speed_kmh"]), "gain": float(r.get("sensor_gain") or 1.0)})

    class P:   # the fields accuracy._match reads
        def __init__(self, row):
            self.bus_id, self.segment_id, t0, t1, self.bri, self.speed, self.recon = row
            self.t_enter_s, self.t_exit_s = t0 / 1e9, t1 / 1e9
    per: dict = {}
    for row in con.execute("select bus_id, segment_id, t_enter_ns, t_exit_ns, bri_m_s2, speed_kmh, "
                           "iri_reconstruction_m_per_km from passes where flags = '' or flags is null"):
        p = P(row)
        tp = _match(p, truth)
        if p.segment_id not in seg or tp is None or p.recon is None or not np.isfinite(p.recon):
            continue
        per.setdefault(p.segment_id, []).append((p.bri, p.speed, tp["gain"], tp["bri"], tp["speed_kmh"]))
    rows = []
    for sid, v in per.items():
        s = seg[sid]
        if len(v) < 5 or float(s["length_m"]) < 80:
            continue
        a = np.array(v)
        true = float(s["iri_m_per_km"])
        e = [float(np.nanmedian(b / table.b1_at(sp))) / true - 1 for b, sp in     # NaN: outside the speeds
             ((a[:, 0], a[:, 1]), (a[:, 0] / a[:, 2], a[:, 1]), (a[:, 3], a[:, 4]))]
        rows.append((*e, float(s.get("waviness") or 2.0), float(s["chainage_from_m"]) == 0.0))
    r = np.array(rows)
    print(f"\ndemo {out_dir}, table {table_path or 'calibration.json'}: {len(r)} segments ≥ 80 m with ≥ 5 passes")
    print(f"  {'':34s} {'segs':>4s} {'bias':>7s} {'med|err|':>8s} {'p90|err|':>8s}")

    def line(label: str, e: np.ndarray) -> None:
        print(f"  {label:34s} {e.size:4d} {100 * np.median(e):+6.1f}% {100 * np.median(np.abs(e)):7.1f}% "
              f"{100 * np.quantile(np.abs(e), 0.9):7.1f}%")
    line("stored BRI (as mapped)", r[:, 0])
    line("stored BRI / true gain", r[:, 1])
    line("true BRI, true speed (oracle)", r[:, 2])
    for label, m in (("oracle, waviness < 2.2", r[:, 3] < 2.2), ("oracle, waviness 2.2–2.6", (r[:, 3] >= 2.2) & (r[:, 3] < 2.6)),
                     ("oracle, waviness ≥ 2.6", r[:, 3] >= 2.6), ("oracle, segment starts its section", r[:, 4] == 1),
                     ("oracle, inside its section", r[:, 4] == 0)):
        if m.any():
            line(label, r[m, 2])
    k, c = np.polyfit(r[:, 3], np.log1p(r[:, 2]), 1)
    print(f"  oracle log error against waviness: slope {k:+.2f} per unit w (ρ {np.corrcoef(r[:, 3], r[:, 2])[0, 1]:+.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--segments", type=int, default=120)
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", default=None, help="factor names (default: all)")
    ap.add_argument("--demo", default=None, help="only break down a finished demo's output dir (read-only)")
    ap.add_argument("--table", default=None, help="with --demo: the table to read its BRI with (default: its own)")
    a = ap.parse_args()
    if a.demo:
        demo_breakdown(a.demo, a.table)
        return
    nominal = HalfBusParams()
    tables = {"nominal": derive_model_table(profiles=60, class_range="A-B", seed=0),
              "geo": derive_model_table(profiles=60, class_range="A-B", seed=0, seat_ahead_m=nominal.seat_ahead_m,
                                        wheelbase_m=nominal.wheelbase_m),
              "geo_wav": derive_model_table(profiles=60, class_range="A-B", seed=0, seat_ahead_m=nominal.seat_ahead_m,
                                            wheelbase_m=nominal.wheelbase_m, waviness_range=(1.8, 3.0))}
    print(f"{a.segments} segments × {a.passes} passes per factor (same segments and speeds, {SPEEDS_KMH[0]:g}–"
          f"{SPEEDS_KMH[1]:g} km/h), segment 100 m, fs {FS:g} Hz, noise {NOISE} m/s²; per segment the median pass")
    print(f"{'factor':12s} {'table':8s} {'segs':>5s} {'bias':>8s} {'med|err|':>9s} {'p90|err|':>9s}")
    for nm in a.only or FACTORS:
        p = segment_passes(nm, a.segments, a.passes, a.seed)
        for label, b1 in [*((k, t.b1_at) for k, t in tables.items()), ("oracle", oracle_b1(p))]:
            s = score(p, b1)
            print(f"{nm:12s} {label:8s} {s['segments']:5d} {100 * s['bias']:+7.1f}% {100 * s['med']:8.1f}% "
                  f"{100 * s['p90']:8.1f}%", flush=True)


if __name__ == "__main__":
    main()
