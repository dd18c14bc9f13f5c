"""Per-bus seat identification on a realistic demo's store made with pipeline.patch (README.md here).

Reads the store's per-pass seat spectra and seat sensitivities and the demo's truth, and prints:
* ŝ per bus three ways — from the mean of the bus's spectra against a smooth road (the patch's
  rule), jointly with a road term per segment in spatial frequency (passes above --min-speed), and
  "clean": the bus's exact half-bus (truth/buses.csv) identified by bench/seat_identification.py on
  fresh ISO roads (the best any identification can do);
* per bus, the median IRI error of its usable passes on segments ≥ 80 m after each ŝ's correction,
  divided by the bus's *true* sensor gain (so the gains' estimation is left out; the drifting bus too),
  and the spread of those medians between buses.

Run from the repository: ``PYTHONPATH=.:bench .venv/bin/python docs/experiments/seat_identification/analyse.py
--store OUT/segments.sqlite --truth OUT/truth``.
"""

from __future__ import annotations

import argparse
import base64
import sqlite3
from dataclasses import replace

import numpy as np
import pandas as pd
from scipy.sparse import block_diag, coo_matrix, csr_matrix, diags, hstack, vstack
from scipy.sparse.linalg import lsqr

import seat_identification as bench  # bench/seat_identification.py
from busride.edge.sim.fleet import BUS_MODEL_COLUMNS
from busride.edge.sim.halfbus import HalfBusParams
from busride.pipeline.science.quarter_bus import QuarterBusParams, transfer_function

SPECTRUM_FLAGS = {"stop_inside", "hard_braking", "accel_gap", "filter_settling"}
_f = np.fft.rfftfreq(bench.NPERSEG, 1 / bench.FS_SPEC)
F = _f[(_f >= bench.F_LO) & (_f <= bench.F_HI)]
P = bench.projector(F)
NOMINAL = QuarterBusParams.paper()
NOMINAL_M_P = HalfBusParams().m_p


def h(s: float) -> np.ndarray:
    return np.log(np.abs(transfer_function(replace(NOMINAL, m_p=NOMINAL.m_p * s), F)) ** 2)


def decode(text: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), "<f2").astype(float)


def joint(p: pd.DataFrame, lam: float, bins: int = 48) -> dict[str, float]:
    """ŝ per bus with a road term per segment on a log spatial-frequency grid (second-difference
    smoothness ``lam``), the per-pass quadratic in log f projected out, the seat linearised at 1."""
    h0, dh = h(1.0), (h(1.02) - h(0.98)) / 0.04
    buses, segs = sorted(p.bus_id.unique()), sorted(p.segment_id.unique())
    bi, si = {b: i for i, b in enumerate(buses)}, {s: i for i, s in enumerate(segs)}
    v = p.speed_kmh.to_numpy() / 3.6
    lo, hi = np.log(F[0] / v.max()), np.log(F[-1] / v.min())
    step = (hi - lo) / (bins - 1)
    nb, ns, nf = len(buses), len(segs), len(F)
    rows, cols, vals, rhs = [], [], [], []
    for i, r in enumerate(p.itertuples()):
        x = (np.log(F / v[i]) - lo) / step
        k0 = np.clip(np.floor(x).astype(int), 0, bins - 2)
        R = np.zeros((nf, bins))
        R[np.arange(nf), k0], R[np.arange(nf), k0 + 1] = 1 - (x - k0), x - k0
        A = np.hstack([(P @ dh)[:, None], P @ R])
        rr, cc = np.nonzero(A)
        rows += list(rr + i * nf)
        cols += [bi[r.bus_id] if c == 0 else nb + si[r.segment_id] * bins + c - 1 for c in cc]
        vals += list(A[rr, cc])
        rhs += list(P @ (r.spec - h0))
    A = coo_matrix((vals, (rows, cols)), shape=(len(p) * nf, nb + ns * bins)).tocsr()
    D = diags([1, -2, 1], [0, 1, 2], shape=(bins - 2, bins))
    smooth = hstack([csr_matrix((ns * (bins - 2), nb)), block_diag([D] * ns)]) * lam
    ridge = hstack([csr_matrix((ns * bins, nb)), diags([0.05] * (ns * bins))])
    sol = lsqr(vstack([A, smooth, ridge]).tocsr(), np.r_[rhs, np.zeros(smooth.shape[0] + ridge.shape[0])],
               atol=1e-10, btol=1e-10, iter_lim=20000)[0]
    return {b: 1.0 + float(sol[bi[b]]) for b in buses}


def clean(truth_buses: pd.DataFrame, passes: int = 80) -> dict[str, float]:
    out = {}
    for b, row in truth_buses.iterrows():
        bus = HalfBusParams(**{f: float(row[c]) for f, c in BUS_MODEL_COLUMNS})
        rng = np.random.default_rng([7, int(str(b)[-3:])])
        spectra = []
        for _ in range(passes):
            acc, _x, v, _true = bench.one_pass(bus, rng)
            spectra.append(bench.log_spectrum(acc, v)[1])
        out[b] = bench.identify(np.mean(spectra, axis=0), F)[0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--truth", required=True)
    ap.add_argument("--min-speed", type=float, default=30.0, help="km/h, the joint fit's passes (default 30)")
    ap.add_argument("--lam", type=float, default=3.0, help="the road terms' smoothness weight (default 3)")
    a = ap.parse_args()
    tb = pd.read_csv(f"{a.truth}/buses.csv").set_index("bus_id")
    ts = pd.read_csv(f"{a.truth}/segments.csv").set_index("segment_id")
    con = sqlite3.connect(a.store)
    p = pd.read_sql("SELECT bus_id, segment_id, speed_kmh, flags, seat_spectrum FROM passes WHERE seat_spectrum != ''", con)
    p = p[[not (set(x.split(";")) & SPECTRUM_FLAGS) if x else True for x in p["flags"]]].reset_index(drop=True)
    p["spec"] = [decode(s) for s in p.seat_spectrum]
    smooth_road = {b: bench.identify(np.mean(np.stack(g.spec), axis=0), F)[0] for b, g in p.groupby("bus_id") if len(g) >= 30}
    fast = p[p.speed_kmh > a.min_speed].reset_index(drop=True)
    ways = {"none": {}, "smooth road (the patch)": smooth_road, f"joint, > {a.min_speed:g} km/h": joint(fast, a.lam),
            "clean (exact half-bus)": clean(tb)}
    q = pd.read_sql("SELECT bus_id, segment_id, flags, iri_reconstruction_m_per_km r, iri_seat_sensitivity_m_per_km s "
                    "FROM passes", con)
    q = q[(q["flags"] == "") & q.segment_id.isin(ts.index) & q.r.notna()]
    q = q[ts.loc[q.segment_id, "length_m"].to_numpy() >= 80]
    q["true"] = ts.loc[q.segment_id, "iri_m_per_km"].to_numpy()
    steady = q[~q.bus_id.isin(tb.index[tb.drift_at_s.notna()])]
    print(f"{len(p)} passes with a spectrum, {len(fast)} above {a.min_speed:g} km/h; {steady.bus_id.nunique()} steady buses")
    print("bus      true m_p  " + "  ".join(f"{w[:12]:>12s}" for w in ways if w != "none"))
    for b in sorted(tb.index):
        print(f"{b:8s} {tb.m_p_ratio[b] / NOMINAL_M_P:8.3f}  " + "  ".join(
            f"{ways[w].get(b, float('nan')):12.3f}" for w in ways if w != "none"))
    for w, est in ways.items():
        med = []
        for b, g in steady.groupby("bus_id"):
            s = est.get(b, np.nan)
            iri = g.r + (np.log(s) / np.log(0.95)) * (g.s - g.r) if np.isfinite(s) else g.r
            med.append(float(np.median(iri / tb.gain[b] / g.true - 1)))
        m = np.array(med)
        print(f"{w:28s} per-bus median IRI error: sd {m.std(ddof=1):.3f}, mean {m.mean():+.3f}, "
              f"worst from the mean {np.abs(m - m.mean()).max():.3f}")


if __name__ == "__main__":
    main()
