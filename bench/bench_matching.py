"""Map-matching benchmark on the Coquimbo – La Serena network (2,530 directed km, real GTFS routes).

Figures: network load + segmentation time; matcher set-up time; points/s of the project's online
FleetMatcher with 1, 100 and 1,000 concurrent buses (all buses' newest fixes pushed together each
second) and its on-route accuracy; the same traces matched by fastmm (C++ FMM, offline per trace,
``pip install fastmm==0.3.2``) in the same run; memory per bus of matcher state.

    .venv/bin/python bench/bench_matching.py [--data DIR] [--seconds 120] [--json FILE]

``--json FILE`` writes {"busride": {"1": {"points_per_s", "on_route", …}, "100": …, "1000": …},
"fastmm": {same keys, or null when fastmm is not installed}, "ratio_busride_over_fastmm": {…}}.
fastmm is a benchmark-only comparison, never a dependency of busride.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from busride.pipeline.matching import FleetMatcher, route_path  # noqa: E402
from busride.pipeline.matching.synth import make_trace  # noqa: E402
from busride.pipeline.network import load_network  # noqa: E402
from busride.pipeline.network.geom import densify  # noqa: E402


def on_route(sec, x, y, rp, tol=3.0):
    from scipy.spatial import cKDTree

    d, _ = cKDTree(densify(rp.xy, 0.5)[0]).query(np.column_stack([x, y]))
    return np.isin(sec, rp.all_sections) | (d <= tol)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    here = Path(__file__).resolve().parents[1]
    default = next((p for p in (here.parent / "shared/data", Path("/work/shared/data")) if p.exists()), Path("/work/shared/data"))
    ap.add_argument("--data", type=Path, default=default, help="folder holding coquimbo_osm_network/")
    ap.add_argument("--seconds", type=int, default=120, help="seconds of 1 Hz fixes per bus in the fleet runs (default 120)")
    ap.add_argument("--no-fastmm", action="store_true", help="skip the fastmm comparison")
    ap.add_argument("--fleets", type=int, nargs="+", default=[1, 100, 1000], help="fleet sizes (default 1 100 1000)")
    ap.add_argument("--json", help="also write points/s and on-route per fleet size to this JSON file")
    ap.add_argument("--latency", action="store_true", help="instead: segment exit -> crossing emitted, in trace time, "
                    "on bench_fleet's traffic (Singapore extract, a 20 s stop every 600 m)")
    ap.add_argument("--latency-buses", type=int, default=120, help="buses of the latency run (default 120)")
    ap.add_argument("--kernel", choices=["numba", "numpy"], help="matcher kernels (default: the matcher's default)")
    ap.add_argument("--option", action="append", default=[], metavar="NAME=VALUE",
                    help="a MatchConfig field for the matcher under test, e.g. converge_margin=6 (repeatable)")
    a = ap.parse_args()
    a.match_kw = _match_options(a)
    out: dict = {"machine": {"cores": os.cpu_count(), "load_avg_at_start": os.getloadavg()}, "busride": {}, "fastmm": {},
                 "ratio_busride_over_fastmm": {}, "matcher_options": a.match_kw}
    try:
        return _latency(a, out) if a.latency else _run(a, out)
    finally:
        if a.json:
            out["machine"]["load_avg_at_end"] = os.getloadavg()
            Path(a.json).write_text(json.dumps(out, indent=1))


def _match_options(a) -> dict:
    """--kernel and every --option NAME=VALUE as FleetMatcher keywords (values typed as the field's default)."""
    from busride.pipeline.matching.matcher import MatchConfig

    kw: dict = {} if a.kernel is None else {"kernel": a.kernel}
    defaults = MatchConfig()
    for o in a.option:
        name, sep, value = o.partition("=")
        if not sep or not hasattr(defaults, name):
            raise SystemExit(f"--option {o!r}: expected NAME=VALUE with NAME a MatchConfig field")
        kw[name] = type(getattr(defaults, name))(value)
    return kw


def _latency(a, out: dict) -> int:
    """Exit -> emitted latency of the matcher alone, in trace time (no machine load in it): every
    bus of bench_fleet's traffic pushed fix by fix with speed and hdop, as the pipeline stage does;
    latency = time of the fix whose push returned the crossing - the crossing's exit time."""
    import fleet_traffic as ft  # bench/ is on sys.path when run as a script

    net = ft.load_network()
    traces = ft.make_traces(net)
    n, secs = a.latency_buses, a.seconds
    rng = np.random.default_rng(1)
    trace_of = np.arange(n) % len(traces)
    phase = np.array([rng.integers(0, max(1, len(traces[k]) - secs - 2)) for k in trace_of])
    ids = [ft.bus_id(b) for b in range(n)]
    m = FleetMatcher(net, **a.match_kw)
    # the truth of the same traces (fleet_traffic.make_traces is deterministic: same routes, stops, seeds)
    from busride.pipeline.matching.synth import make_trace

    truth = []
    for rid in sorted(net.routes):
        rp = route_path(net, rid)
        stops = tuple((s, 20.0) for s in np.arange(400.0, rp.length_m - 100.0, 600.0))
        for seed in range(3):
            tr = make_trace(net, rp, v_mps=9.0, stops=stops, seed=seed)
            byseg: dict = {}
            for sid, te, tx in tr.crossings:
                byseg.setdefault(sid, []).append((te - tr.t_s[0], tx - tr.t_s[0]))
            truth.append(byseg)
    err_exit = []
    lat_s, crossings, complete = [], 0, 0
    c = time.process_time()
    for k in range(secs):
        i = np.minimum(phase + k, [len(traces[j]) - 1 for j in trace_of])
        la = np.array([traces[j].lat[ii] for j, ii in zip(trace_of, i)])
        lo = np.array([traces[j].lon[ii] for j, ii in zip(trace_of, i)])
        sp = np.array([traces[j].speed[ii] for j, ii in zip(trace_of, i)])
        for cr in m.push(ids, np.full(n, float(k)), la, lo, speed=sp, hdop=np.full(n, 0.9)):
            crossings += 1
            complete += cr.complete
            if k >= 60 and cr.complete:  # past the warm-up (lag + first stops), passes the map would show
                lat_s.append(k - cr.t_exit_s)
                b = int(cr.bus_id[1:])
                tt = truth[trace_of[b]].get(cr.segment_id)
                if tt:  # the truth pass nearest in time (a route may pass a segment twice)
                    te, tx = min(tt, key=lambda p: abs(p[1] - (cr.t_exit_s + phase[b])))
                    err_exit.append(cr.t_exit_s + phase[b] - tx)
    cel = time.process_time() - c
    q = np.asarray(lat_s)
    res = {"buses": n, "seconds": secs, "crossings": crossings, "complete": complete, "measured": len(q),
           "cpu_s": cel, "kernel": getattr(m, "kernel", "numpy")}
    for p in (50, 90, 95, 99):
        res[f"p{p}_s"] = float(np.percentile(q, p)) if len(q) else None
    res["max_s"] = float(q.max()) if len(q) else None
    res["over_5_s"] = int((q > 5.0).sum())
    res["over_10_s"] = int((q > 10.0).sum())
    res["hist_1s"] = np.bincount(np.minimum(q, 30).astype(int), minlength=31).tolist() if len(q) else []  # [k, k+1) s; 30 = ≥ 30 s
    e = np.abs(np.asarray(err_exit))
    res["exit_error_vs_truth"] = {"n": len(e), "p50_s": float(np.median(e)), "p90_s": float(np.percentile(e, 90)),
                                  "p99_s": float(np.percentile(e, 99)), "over_5_s": int((e > 5).sum())}
    out["latency"] = res
    print("matcher exit -> emitted latency (trace time): " + ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}"
                                                                      for k, v in res.items()))
    return 0


def _run(a, out: dict) -> int:
    d = a.data / "coquimbo_osm_network"
    t0 = time.perf_counter()
    net = load_network([d / "links.geojson.gz", d / "gtfs_coquimbo.zip"])
    t1 = time.perf_counter()
    seg = net.segments()
    t2 = time.perf_counter()
    print(f"network: {net}\n  load {t1 - t0:.2f} s, segmentation {t2 - t1:.2f} s "
          f"({seg.n_sections} sections, {seg.n_segments} segments, snapshot {seg.snapshot_hash})")
    m0 = FleetMatcher(net)
    t3 = time.perf_counter()
    print(f"matcher set-up (candidate index + bounded path table, {m0.graph.keys.size} pairs, "
          f"{m0.graph.nbytes / 1e6:.0f} MB): {t3 - t2:.2f} s")
    rps = [route_path(net, rid) for rid in net.routes]
    rps = [r for r in rps if r.length_m > 1000]
    t4 = time.perf_counter()
    print(f"route paths: {[round(r.length_m) for r in rps]} m ({t4 - t3:.2f} s)")

    # ---- traces: one long trip per route for the single bus; fleets cycle routes and seeds
    def fleet(n, seconds):
        trs = []
        for i in range(n):
            rp = rps[i % len(rps)]
            tr = make_trace(net, rp, sigma_m=7.0, outlier_frac=0.02, stops=((600.0, 20.0),), seed=1000 + i)
            # start each bus at a different place along its trip
            k0 = (i * 37) % max(1, len(tr.t_s) - seconds)
            sl = slice(k0, k0 + seconds)
            trs.append((rp, tr.t_s[sl] - tr.t_s[k0], tr.lat[sl], tr.lon[sl]))
        return trs

    results = []
    all_traces = {}
    for n in a.fleets:
        secs = 100000 if n == 1 else a.seconds
        trs = fleet(n, secs)
        all_traces[n] = trs
        m = FleetMatcher(net, keep_matched=True, **a.match_kw)
        T = max(len(x[1]) for x in trs)
        ids = np.array([f"bus{i}" for i in range(n)])
        # per second: the fixes of all buses that have one
        tt = np.full((n, T), np.nan)
        la = np.full((n, T), np.nan)
        lo = np.full((n, T), np.nan)
        for i, (_, t, lat, lon) in enumerate(trs):
            tt[i, : len(t)], la[i, : len(t)], lo[i, : len(t)] = t, lat, lon
        npts = int(np.isfinite(tt).sum())
        s, c = time.perf_counter(), time.process_time()
        ncr = 0
        for k in range(T):
            ok = np.isfinite(tt[:, k])
            ncr += len(m.push(ids[ok], tt[ok, k], la[ok, k], lo[ok, k]))
        ncr += len(m.flush())
        el, cel = time.perf_counter() - s, time.process_time() - c
        mt = m.pop_matched()
        bus_idx = np.array([int(b[3:]) for b in mt.bus_id])
        good = np.zeros(len(bus_idx), bool)
        for i in np.unique(bus_idx):
            w = bus_idx == i
            good[w] = on_route(mt.section[w], mt.x[w], mt.y[w], trs[i][0])
        results.append((n, npts, el, good.mean(), m.state_bytes_per_bus, cel))
        out["busride"][str(n)] = {"points_per_s": npts / el, "points_per_cpu_s": npts / cel, "on_route": float(good.mean()),
                                  "points": npts, "seconds": el,
                                  "crossings": ncr, "state_kib_per_bus": m.state_bytes_per_bus / 1024, "kernel": m.kernel}
        print(f"busride FleetMatcher ({m.kernel}), {n:5d} buses: {npts:7d} fixes in {el:6.2f} s = {npts / el:9.0f} points/s, "
              f"({npts / cel:.0f} per CPU second), on-route {good.mean():.4f}, {ncr} crossings, state {m.state_bytes_per_bus / 1024:.1f} KiB/bus")

    if a.no_fastmm:
        out["fastmm"] = None
        return 0
    try:
        import fastmm
    except ImportError as exc:
        print(f"fastmm: not installed ({exc}); pip install fastmm==0.3.2")
        out["fastmm"] = None
        return 0
    s = time.perf_counter()
    fn = fastmm.Network()
    for e in range(net.n_edges):
        fn.add_edge(e, source=int(net.edge_u[e]), target=int(net.edge_v[e]), geom=[tuple(p) for p in net.edge_xy(e).tolist()])
    fn.finalize()
    cache = Path("/tmp/busride_fastmm_ubodt")
    cache.mkdir(exist_ok=True)
    fm = fastmm.FastMapMatch(fn, fastmm.TransitionMode.SHORTEST, max_distance_between_candidates=300.0, cache_dir=cache)
    print(f"fastmm set-up (network + UBODT delta 300 m, cached in {cache}): {time.perf_counter() - s:.2f} s")
    for n, npts, el, acc, _, cel in results:
        trs = all_traces[n]
        xyts = []
        for rp, t, lat, lon in trs:
            xy = net.to_xy(lon, lat)
            xyts.append(fastmm.Trajectory.from_xyt_tuples([(float(x), float(y), float(tt)) for (x, y), tt in zip(xy, t)]))
        s, c = time.perf_counter(), time.process_time()
        res = [fm.match(tr, max_candidates=8, candidate_search_radius=50.0, gps_error=7.0, reverse_tolerance=30.0) for tr in xyts]
        fel, fcel = time.perf_counter() - s, time.process_time() - c
        good = tot = 0
        for (rp, t, _, _), r in zip(trs, res):
            secs, xs, ys = [], [], []
            for sub in r.subtrajectories:
                if sub.error_code != fastmm.MatchErrorCode.SUCCESS:
                    continue
                for sgm in sub.segments:
                    p = sgm.p0
                    e = sgm.edges[0].edge_id
                    secs.append(seg.edge_section[e])
                    xs.append(p.x)
                    ys.append(p.y)
            tot += len(t)
            if secs:
                good += int(on_route(np.array(secs), np.array(xs), np.array(ys), rp).sum())
        out["fastmm"][str(n)] = {"points_per_s": npts / fel, "points_per_cpu_s": npts / fcel, "on_route": good / tot,
                                 "points": npts, "seconds": fel}
        out["ratio_busride_over_fastmm"][str(n)] = (npts / el) / (npts / fel)
        out.setdefault("cpu_ratio_busride_over_fastmm", {})[str(n)] = fcel / cel
        print(f"fastmm 0.3.2 (offline),      {n:5d} buses: {npts:7d} fixes in {fel:6.2f} s = {npts / fel:9.0f} points/s, "
              f"({npts / fcel:.0f} per CPU second), on-route {good / tot:.4f} (unmatched fixes count as off-route)   "
              f"[busride/fastmm speed ratio {(npts / el) / (npts / fel):.2f}, per CPU second {fcel / cel:.2f}]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
