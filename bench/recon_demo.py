"""The reconstruction's error on the realistic demo's own passes, decomposed (issue 14).

Regenerates the demo's simulated city (same network, routes, seed and scenario as `busride demo`)
without Zenoh or the pipeline: each bus's noise-free seat acceleration (its own half-bus), its
true chainage at every sample, and the truth passes. Per full pass it reconstructs the segment's
IRI from the *exact* record (true positions, [entry − 30 m, exit + 20 m]) with the pipeline's
estimator (nominal quarter-bus, the half-bus's nominal seat geometry), then scores it against

* ``truth_section``: the simulator's truth (golden car restarted at the section's start);
* ``truth_path``: the golden car run continuously along the bus's own path (the profiles of the
  sections it drove, joined), started 60 m before the segment (ASTM E1926 on a continuous run);

and, optionally (``--store DB``), the pipeline's stored reconstruction of the same pass (matched as
the accuracy report matches), so the pipeline's own effects (GPS positions, windowing, sensor gain,
noise) separate from the science.

    .venv/bin/python bench/recon_demo.py --duration 3600 --out /tmp/recon_demo.csv [--store DB]
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time

import numpy as np

from busride.app.demo import FLEET, demo_routes, load_demo_network
from busride.edge.sim.fleet import FleetSim, SimParams
from busride.edge.sim.halfbus import HalfBusBank, HalfBusParams, axle_inputs
from busride.edge.sim.network import from_pipeline_network
from busride.edge.sim.scenario import apply_scenario
from busride.pipeline.science.iri import rectified_slope
from busride.pipeline.science.quarter_bus import QuarterBusParams
from busride.pipeline.science.reconstruction import ReconstructionError, reconstruct_iri
from busride.edge.sim import truth as _truth

LEAD, TRAIL = 30.0, 20.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--buses", type=int, default=16)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scenario", default="realistic")
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--out", default="/tmp/recon_demo.csv")
    ap.add_argument("--max-passes", type=int, default=0, help="0: all full passes")
    ap.add_argument("--only-buses", type=int, default=0, help="decompose only the first N buses (0: all)")
    a = ap.parse_args(argv)
    t_start = time.monotonic()
    network = load_demo_network()
    sim_net = from_pipeline_network(network)
    params = SimParams(n_buses=a.buses, duration_s=a.duration, seed=a.seed, rate_hz=750.0, fleet=FLEET,
                       epoch_ns=1796112000 * 10**9)
    params = apply_scenario(params, a.scenario)
    sim = FleetSim(sim_net, demo_routes(sim_net), params=params, time_scale=0.0)
    fs = sim.fs_out
    nominal = HalfBusParams()
    geo = (nominal.seat_ahead_m, nominal.wheelbase_m) if params.seat_model == "half-bus" else (0.0, 0.0)
    qb = QuarterBusParams.paper()
    n_total = int(np.floor(params.duration_s * fs + 1e-9))
    rows = []
    sec_rough = {}
    for b, bus in enumerate(sim.buses[:a.only_buses or None]):
        rate = fs * (1.0 + bus.clock.drift)
        model = sim.bus_models[b] if sim.bus_models is not None else None
        # the bus's whole noise-free seat signal (the simulator's own path, block by block)
        acc = np.empty(n_total, np.float32)
        if model is not None:
            bank = HalfBusBank(fs, [model], sim.oversample)
            blk = int(60 * fs)
            for k0 in range(0, n_total, blk):
                n = min(blk, n_total - k0)
                s, _ = bus.profile.at(bank.internal_times(k0, n, rate))
                zf, zr = axle_inputs(sim.network, sim.surface, bus.itinerary, s, model)
                acc[k0:k0 + n] = bank.process(zf[None], zr[None])[0]
        else:
            raise SystemExit("only the half-bus scenario is decomposed here")
        t = np.arange(n_total) / rate
        s_all, v_all = bus.profile.at(t)
        pp = bus.passes
        noise = np.random.default_rng(1000 + b).standard_normal(n_total) * a.noise
        for j in range(len(pp.segment_id)):
            if not pp.full[j] or pp.t_enter[j] < params.warmup_s:
                continue
            sid = pp.segment_id[j]
            sec, seg = sim.network.segment(sid)
            ke, kx = int(np.ceil(pp.t_enter[j] * rate)), int(np.ceil(pp.t_exit[j] * rate))
            seg_len = seg.length_m
            s_in_true = float(bus.profile.at(np.array([pp.t_enter[j]]))[0][0])
            m = (s_all >= s_in_true - LEAD) & (s_all <= s_in_true + seg_len + TRAIL)
            i0, i1 = int(np.argmax(m)), int(m.size - np.argmax(m[::-1]))
            if i0 == 0 or i1 >= n_total - 1:
                continue
            x = s_all[i0:i1]
            spd = np.maximum(np.gradient(x) * rate, 0.3)
            xc = x[0] + np.concatenate(([0.0], np.cumsum(0.5 * (spd[1:] + spd[:-1]) / rate)))
            ks, kend = np.searchsorted(x, [s_in_true, s_in_true + seg_len])
            st, en = float(xc[min(ks, xc.size - 1)]), float(xc[min(kend, xc.size - 1)])
            row = {"bus": bus.bus_id, "segment_id": sid, "section_id": sec.section_id, "length_m": seg_len,
                   "seg_from_m": seg.chainage_from_m, "t_enter_s": float(pp.t_enter[j]),
                   "speed_kmh": float(np.mean(v_all[ke:kx]) * 3.6) if kx > ke else math.nan,
                   "speed_sd_kmh": float(np.std(v_all[ke:kx]) * 3.6) if kx > ke else math.nan,
                   "gain": float(sim.gains[b])}
            for name, sig in (("clean", acc[i0:i1].astype(float)), ("noisy", acc[i0:i1] + noise[i0:i1])):
                try:
                    r = reconstruct_iri(sig, rate, spd, st, en, qb, x0_m=float(x[0]), noise_m_s2=a.noise,
                                        model_rel=0.034, seat_ahead_m=geo[0], wheelbase_m=geo[1])
                    row[f"recon_{name}"], row[f"sigma_{name}"] = r.iri_m_per_km, r.sigma_m_per_km
                    row[f"band_frac_{name}"] = r.band_fraction
                except ReconstructionError:
                    row[f"recon_{name}"] = row[f"sigma_{name}"] = row[f"band_frac_{name}"] = math.nan
            # truth along the bus's own path, the golden car started 60 m before the segment
            dx = 0.025
            z = sim.path_elevation(bus.itinerary, np.arange(s_in_true - 60.0, s_in_true + seg_len + 1.0 + 1e-9, dx))
            rs, pos = rectified_slope(z, dx)
            pos = pos + s_in_true - 60.0
            sel = (pos >= s_in_true) & (pos < s_in_true + seg_len)
            row["truth_path"] = 1000.0 * float(rs[sel].mean())
            # predecessor section on the path (the one driven 30 m before)
            k_prev, _ = bus.itinerary.locate(np.array([s_in_true - 30.0]))
            prev = bus.itinerary.pieces[int(k_prev[0])].section_id
            row["prev_section"] = prev if prev != sec.section_id else ""
            rows.append(row)
            if a.max_passes and len(rows) >= a.max_passes:
                break
        print(f"bus {b}: {len(rows)} passes so far, {time.monotonic() - t_start:.0f} s", file=sys.stderr)
        del acc, t, s_all, v_all, noise
    # the simulator's truth per segment (golden car restarted at the section start)
    truth_sec: dict[str, float] = {}
    for sid in {r["section_id"] for r in rows}:
        sec = sim.network.sections[sid]
        surf = sim.surface.section(sid, sec.length_m)
        vals = _truth.segment_iri(surf.elev_m, surf.dx_m, [(g.chainage_from_m, g.chainage_to_m) for g in sec.segments])
        for g, v in zip(sec.segments, vals):
            truth_sec[g.segment_id] = v
        sec_rough[sid] = (int(surf.rough), surf.gd_n0_m3, surf.waviness, surf.iso_class)
    for r in rows:
        r["truth_section"] = truth_sec[r["segment_id"]]
        rough, gd, w, cls = sec_rough[r["section_id"]]
        r.update(rough=rough, gd=gd, waviness=w, iso_class=cls)
        if r["prev_section"]:
            sec = sim.network.sections[r["prev_section"]]
            surf = sim.surface.section(r["prev_section"], sec.length_m)
            r.update(prev_rough=int(surf.rough), prev_gd=surf.gd_n0_m3)
        else:
            r.update(prev_rough="", prev_gd="")
    cols = list(dict.fromkeys(k for r in rows for k in r))
    with open(a.out, "w", newline="") as fh:
        w = csv.DictWriter(fh, cols)
        w.writeheader()
        w.writerows(rows)
    print(f"{len(rows)} passes → {a.out} in {time.monotonic() - t_start:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
