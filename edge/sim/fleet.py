"""Many simulated buses in one process: seat acceleration and GPS records in event-time order.

:class:`FleetSim` plans every bus up front (itinerary, speed profile, clock, GPS track, segment
passes — all cheap, deterministic per seed) and then generates acceleration block by block for
all buses at once: positions from the speed profiles, road input from the hidden surface, one
vectorised quarter-bus bank (state carried across blocks), sensor noise, and the ground-truth
W_k accumulation. Records come out ordered by the true time at which each becomes available (the
end of an acceleration chunk, the time of a fix); each bus's records are in its clock order.

``time_scale``: 0 = as fast as possible; 1 = real time; X = X times real time. Only pacing depends
on it: the records themselves are identical for a given seed whatever the pacing.
"""

from __future__ import annotations

import datetime as _dt
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from busride.edge.sim.bus import SeatBank, oversample_factor, tyre_input
from busride.edge.sim.checks import check_basic
from busride.edge.sim.halfbus import HalfBusBank, HalfBusParams, axle_inputs, draw_bus
from busride.edge.sim.sensor import Drift, bus_gains, check_drifts, check_gain_spread, gain_at
from busride.edge.sim.faults import Fault, FaultBank, check_faults, faults_text
from busride.edge.sim.gps import BusClock, GpsParams, GpsTrack, simulate_track
from busride.edge.sim.network import SimNetwork, from_pipeline_network, grid_pipeline
from busride.edge.sim.paths import grid_loops, load_routes, random_routes
from busride.edge.sim.rng import rng_for
from busride.edge.sim.roads import RoadParams, RoadSurface
from busride.edge.sim.routes import Itinerary, Route, build_itinerary, validate
from busride.edge.sim.speed import SpeedParams, SpeedProfile, build_profile
from busride.edge.sim import truth as _truth
from busride.edge.sources.base import AccelChunk, GpsFix, Record
from busride.pipeline.science.quarter_bus import QuarterBusParams

G0 = 9.80665
# (parameter, buses.csv column: name_unit); masses are ratios to the rear axle's sprung-mass share
BUS_MODEL_COLUMNS = (("m_p", "m_p_ratio"), ("k_p", "k_p_per_s2"), ("c_p", "c_p_per_s"), ("k2", "k2_per_s2"),
                     ("c", "c_per_s"), ("mu", "mu_ratio"), ("k1", "k1_per_s2"), ("tyre_base_m", "tyre_base_m"),
                     ("k2_f", "k2_front_per_s2"), ("c_f", "c_front_per_s"), ("mu_f", "mu_front_ratio"),
                     ("k1_f", "k1_front_per_s2"), ("wheelbase_m", "wheelbase_m"), ("rear_share", "rear_share_ratio"),
                     ("dynamic_index", "dynamic_index_ratio"), ("seat_ahead_m", "seat_ahead_of_rear_axle_m"))
DEFAULT_EPOCH_NS = int(_dt.datetime(2026, 1, 5, 8, 0, tzinfo=_dt.timezone.utc).timestamp()) * 10**9


@dataclass(frozen=True)
class SimParams:
    """Everything that defines a run besides the network and routes (all written to params.json)."""

    n_buses: int = 4
    duration_s: float = 600.0
    seed: int = 0
    rate_hz: float = 750.0
    chunk_s: float = 1.0               # acceleration per record
    block_s: float = 10.0              # generated per vectorised step (memory vs overhead)
    min_internal_hz: float = 400.0     # below this the model runs at a multiple of rate_hz
    noise_mps2: float = 0.02           # white sensor noise σ
    gravity: bool = False              # add +g to the samples (gravity_included=True)
    fleet: str = "sim"
    bus_prefix: str = "bus"
    bus_ids: tuple[str, ...] | None = None   # explicit ids (else <prefix>000, <prefix>001, …)
    epoch_ns: int = DEFAULT_EPOCH_NS   # true time 0 (UTC ns); fixed so runs are reproducible
    clock_offset_s: tuple[float, float] = (-0.5, 0.5)
    clock_drift_ppm: tuple[float, float] = (-30.0, 30.0)
    warmup_s: float = 10.0             # passes entered before this are flagged 'warmup'
    speed: SpeedParams = field(default_factory=SpeedParams)
    road: RoadParams = field(default_factory=RoadParams)
    gps: GpsParams = field(default_factory=GpsParams)
    quarter_bus: QuarterBusParams = field(default_factory=QuarterBusParams.paper)
    # scenario (docs/simulator.md "Scenarios"; busride.edge.sim.scenario sets these together)
    scenario: str = "default"
    seat_model: str = "quarter-bus"        # "quarter-bus": the science core's model; "half-bus": edge/sim/halfbus.py
    truth_weighting: str = "wk-filter"     # "wk-filter": the science core's W_k; "wk-table": edge/sim/wk_table.py
    bus_param_spread: float = 0.0          # half-bus: each parameter of each bus within ± this of nominal
    half_bus: HalfBusParams = field(default_factory=HalfBusParams)   # the nominal half-bus
    sensor_gain_spread: float = 0.0        # each bus's sensor gain uniform within 1 ± this
    drifts: tuple[Drift, ...] = ()         # steps in a bus's gain
    faults: tuple[Fault, ...] = ()         # injected sensor faults (edge/sim/faults.py)

    def check(self) -> None:
        check_basic(self.n_buses, self.duration_s, self.rate_hz, self.chunk_s, self.block_s, self.noise_mps2)
        if self.bus_ids is not None and len(self.bus_ids) != self.n_buses:
            raise ValueError(f"{len(self.bus_ids)} bus ids given for {self.n_buses} buses")
        if self.seat_model not in ("quarter-bus", "half-bus"):
            raise ValueError(f"seat model must be quarter-bus or half-bus, got {self.seat_model!r}")
        if self.truth_weighting not in ("wk-filter", "wk-table"):
            raise ValueError(f"truth weighting must be wk-filter or wk-table, got {self.truth_weighting!r}")
        if not 0.0 <= self.bus_param_spread < 0.5:
            raise ValueError(f"bus parameter spread must be in [0, 0.5), got {self.bus_param_spread}")
        check_gain_spread(self.sensor_gain_spread)
        check_drifts(tuple(self.drifts), self.all_bus_ids(), self.duration_s)
        check_faults(tuple(self.faults), self.all_bus_ids(), self.rate_hz)

    def all_bus_ids(self) -> list[str]:
        return list(self.bus_ids) if self.bus_ids else [f"{self.bus_prefix}{i:03d}" for i in range(self.n_buses)]

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class BusPlan:
    index: int
    bus_id: str
    route: Route
    start_s: float
    itinerary: Itinerary
    profile: SpeedProfile
    clock: BusClock
    gps: GpsTrack
    passes: _truth.PassPlan


class FleetSim:
    """A deterministic simulated fleet.

    >>> sim = FleetSim(n_buses=2, duration_s=60, seed=1)
    >>> for rec in sim.records(): ...          # AccelChunk / GpsFix
    >>> sim.write_truth("truth/")
    """

    def __init__(self, network: SimNetwork | None = None, routes: list[Route] | None = None, n_buses: int = 4,
                 duration_s: float = 600.0, seed: int = 0, rate_hz: float = 750.0, *, params: SimParams | None = None,
                 time_scale: float = 0.0, **overrides) -> None:
        if params is None:
            params = SimParams(n_buses=n_buses, duration_s=duration_s, seed=seed, rate_hz=rate_hz, **overrides)
        params.check()
        if time_scale < 0 or not np.isfinite(time_scale):
            raise ValueError(f"--time-scale must be ≥ 0 (0 = as fast as possible), got {time_scale}")
        self.params = params
        self.time_scale = float(time_scale)
        n_routes = max(1, min(params.n_buses, 6))
        if network is None:
            network, nodes = grid_pipeline()
            routes = routes or grid_loops(network, nodes, n_routes, params.seed)
        elif not isinstance(network, SimNetwork):
            network = from_pipeline_network(network)          # a pipeline.network.Network
        self.network = network
        if not routes and network.source is not None and network.source.routes:
            routes = load_routes([], network)
        self.routes = routes or random_routes(network, n_routes, params.seed)
        if not self.routes:
            raise ValueError("no routes: the network has no road a bus can drive")
        for r in self.routes:
            validate(r, self.network)
        self.surface = RoadSurface(params.seed, params.road)
        self._stop = threading.Event()
        self._done = False
        self._acc: _truth.BriAccumulator | None = None
        self.generated_s = 0.0
        self.fs_out = float(params.rate_hz)
        self.oversample = oversample_factor(self.fs_out, params.min_internal_hz)
        self.buses = [self._plan(i) for i in range(params.n_buses)]
        # the bus models of the half-bus path (each bus its own, drawn per bus index) and the sensors
        self.bus_models = ([draw_bus(params.seed, i, params.bus_param_spread, params.half_bus) for i in range(params.n_buses)]
                           if params.seat_model == "half-bus" else None)
        self.gains = bus_gains(params.seed, params.n_buses, params.sensor_gain_spread)
        by_bus = {d.bus_id: d for d in params.drifts}
        self.drifts: list[Drift | None] = [by_bus.get(b.bus_id) for b in self.buses]

    # ---- planning ------------------------------------------------------------------------------
    def _plan(self, i: int) -> BusPlan:
        p = self.params
        route = self.routes[i % len(self.routes)]
        on_route = [j for j in range(p.n_buses) if j % len(self.routes) == i % len(self.routes)]
        g = rng_for(p.seed, "bus", i)
        rank = on_route.index(i)
        start_s = (rank / len(on_route) + g.uniform(0.0, 0.5 / len(on_route))) * route.length_m
        need = p.duration_s * p.speed.cruise_max_kmh / 3.6 + 500.0
        it = build_itinerary(route, self.network, p.seed, start_s, need)
        prof = build_profile(it.course, p.speed, p.seed, i, p.duration_s)
        clock = BusClock(float(g.uniform(*p.clock_offset_s)), float(g.uniform(*p.clock_drift_ppm)) * 1e-6)
        n_fix = int(np.floor(p.duration_s * p.gps.rate_hz))
        t_fix = np.arange(n_fix) / p.gps.rate_hz
        s, v = prof.at(t_fix)
        x, y, h = it.position(s, self.network)
        track = _without_layovers(simulate_track(rng_for(p.seed, "gps", i), p.gps, t_fix, x, y, v, h), prof,
                                   it.course.layovers_s)
        bus_id = p.bus_ids[i] if p.bus_ids else f"{p.bus_prefix}{i:03d}"
        return BusPlan(i, bus_id, route, float(start_s), it, prof, clock, track, self._pass_plan(it, prof))

    def _pass_plan(self, it: Itinerary, prof: SpeedProfile) -> _truth.PassPlan:
        seg_ids, sec_ids, s_in, s_out, full = [], [], [], [], []
        for k, pc in enumerate(it.pieces):
            sec = self.network.sections[pc.section_id]
            for g in sec.segments:
                a, b = max(g.chainage_from_m, pc.c0), min(g.chainage_to_m, pc.c1)
                if b - a < 1e-6:
                    continue
                seg_ids.append(g.segment_id)
                sec_ids.append(sec.section_id)
                s_in.append(it.piece_start_s[k] + a - pc.c0)
                s_out.append(it.piece_start_s[k] + b - pc.c0)
                full.append(a <= g.chainage_from_m + 1e-6 and b >= g.chainage_to_m - 1e-6)
        t_in, t_out = _time_at(prof, np.array(s_in)), _time_at(prof, np.array(s_out))
        done = t_out <= self.params.duration_s
        sel = np.flatnonzero(done)
        return _truth.PassPlan([seg_ids[j] for j in sel], [sec_ids[j] for j in sel], t_in[sel], t_out[sel],
                               np.asarray(full, bool)[sel], (np.array(s_out) - np.array(s_in))[sel])

    # ---- generation ----------------------------------------------------------------------------
    def stop(self) -> None:
        """Ask a running :meth:`records` to end after the record in hand (thread/signal safe)."""
        self._stop.set()

    def records(self) -> Iterator[Record]:
        """All records of the run in availability order, paced by ``time_scale``."""
        if self._done:
            raise RuntimeError("this FleetSim has run to the end; make a new one (same seed → same records)")
        self._stop.clear()
        p = self.params
        nb = len(self.buses)
        half = self.bus_models is not None
        bank: SeatBank | HalfBusBank = (HalfBusBank(self.fs_out, self.bus_models, self.oversample) if self.bus_models is not None
                                        else SeatBank(self.fs_out, nb, p.quarter_bus, p.min_internal_hz))
        if p.truth_weighting == "wk-table":
            from busride.edge.sim.wk_table import WkTableFilter
            wk: Any = WkTableFilter(self.fs_out, nb)
        else:
            from busride.pipeline.science.wk import WkFilter
            wk = WkFilter(self.fs_out, nb)
        steady = [g == 1.0 and d is None for g, d in zip(self.gains, self.drifts)]
        faults = FaultBank(tuple(p.faults), [b.bus_id for b in self.buses], self.fs_out, p.seed)
        n_chunk = int(round(p.chunk_s * self.fs_out))
        n_block_out = int(round(p.block_s * self.fs_out))
        n_total = int(np.floor(p.duration_s * self.fs_out + 1e-9))
        rates = np.array([self.fs_out * (1.0 + b.clock.drift) for b in self.buses])    # samples per true second
        self._acc = _truth.BriAccumulator([b.passes for b in self.buses], rates)
        self._complete = False
        gps_ptr = [0] * nb
        wall0 = time.monotonic()
        k0 = 0
        block = 0
        while k0 < n_total and not self._stop.is_set():
            n_out = min(n_block_out, n_total - k0)
            zr = np.empty((nb, n_out * bank.oversample))
            zf = np.empty((nb, n_out * bank.oversample)) if half else zr
            for b, bus in enumerate(self.buses):
                s, _ = bus.profile.at(bank.internal_times(k0, n_out, rates[b]))
                if self.bus_models is not None:
                    zf[b], zr[b] = axle_inputs(self.network, self.surface, bus.itinerary, s, self.bus_models[b])
                else:
                    zr[b] = tyre_input(self.network, self.surface, bus.itinerary, s, p.quarter_bus)
            acc = bank.process(zf, zr) if isinstance(bank, HalfBusBank) else bank.process(zr)
            self._acc.add(k0, wk.process(acc))
            out: list[tuple[float, int, int, Record]] = []
            for b, bus in enumerate(self.buses):
                noise = rng_for(p.seed, "noise", b, block).standard_normal(n_out) * p.noise_mps2
                seat = acc[b]
                if not steady[b]:   # the sensor's gain scales the seat's motion (not the truth, not g, not noise)
                    seat = seat * gain_at(self.gains[b], self.drifts[b], (k0 + np.arange(n_out)) / rates[b])
                if faults:   # injected sensor faults: a mount resonance, then the sensor's full scale
                    seat = faults.mount(b, seat)
                sig = (seat + noise + (G0 if p.gravity else 0.0)).astype(np.float32)
                if faults:
                    sig = faults.saturate(b, sig)
                for j in range(0, n_out, n_chunk):
                    kc = k0 + j
                    t0_ns = p.epoch_ns + int(round(bus.clock.offset_s * 1e9)) + (kc * 10**9) // int(self.fs_out)
                    if faults:   # a lost chunk, a jittery header time
                        sent, dt_ns = faults.chunk(b, kc // n_chunk, p.chunk_s)
                        if not sent:
                            continue
                        t0_ns += dt_ns
                    rec = AccelChunk(bus.bus_id, t0_ns, self.fs_out, sig[j:j + n_chunk].copy(), p.gravity)
                    out.append(((kc + min(n_chunk, n_out - j)) / rates[b], 0, b, rec))
                t_end = (k0 + n_out) / rates[b]
                gp, tr = gps_ptr[b], bus.gps
                while gp < tr.t_true_s.size and tr.t_true_s[gp] < t_end:
                    out.append((float(tr.t_true_s[gp]), 1, b, self._fix(bus, gp)))
                    gp += 1
                gps_ptr[b] = gp
            out.sort(key=lambda r: (r[0], r[1], r[2]))
            for t_avail, _, _, rec in out:
                if self._stop.is_set():
                    break
                if self.time_scale > 0:
                    delay = wall0 + t_avail / self.time_scale - time.monotonic()
                    if delay > 0 and self._stop.wait(delay):
                        break
                yield rec
            k0 += n_out
            block += 1
        self._done = not self._stop.is_set()
        self._complete = k0 >= n_total
        self.generated_s = k0 / self.fs_out          # bus-clock seconds generated (all buses)

    def _fix(self, bus: BusPlan, j: int) -> GpsFix:
        tr = bus.gps
        lat, lon = self.network.to_wgs84(tr.x_m[j], tr.y_m[j])
        t_bus = bus.clock.to_bus(tr.t_true_s[j])
        return GpsFix(bus.bus_id, self.params.epoch_ns + int(round(float(t_bus) * 1e9)), round(float(lat), 8),
                      round(float(lon), 8), round(float(tr.alt_m[j]), 2), round(float(tr.speed_mps[j]), 3),
                      round(float(tr.course_deg[j]), 2), float(tr.hdop[j]))

    # ---- ground truth --------------------------------------------------------------------------
    def run(self) -> int:
        """Generate everything without pacing (for truth only); returns the number of records."""
        scale, self.time_scale = self.time_scale, 0.0
        try:
            return sum(1 for _ in self.records())
        finally:
            self.time_scale = scale

    def pass_rows(self) -> list[dict]:
        p = self.params
        rows = []
        for b, bus in enumerate(self.buses):
            pp = bus.passes
            bri = self._acc.bri(b)
            for j in range(len(pp.segment_id)):
                if not np.isfinite(bri[j]):
                    continue                      # not reached: the run was stopped before this pass ended
                t0, t1 = float(pp.t_enter[j]), float(pp.t_exit[j])
                tt = np.linspace(t0, t1, 21)
                _, vv = bus.profile.at(tt)
                flags = [] if pp.full[j] else ["partial"]
                if t0 < p.warmup_s:
                    flags.append("warmup")
                rows.append({
                    "bus_id": bus.bus_id, "segment_id": pp.segment_id[j], "section_id": pp.section_id[j],
                    "t_enter_s": t0, "t_exit_s": t1,
                    "t_enter_ns": p.epoch_ns + int(round(float(bus.clock.to_bus(t0)) * 1e9)),
                    "t_exit_ns": p.epoch_ns + int(round(float(bus.clock.to_bus(t1)) * 1e9)),
                    "speed_kmh": (float(pp.length_m[j]) / (t1 - t0) * 3.6) if t1 > t0 else float("nan"),
                    "speed_sd_kmh": float(np.std(vv) * 3.6), "bri_m_s2": float(bri[j]), "flags": ";".join(flags),
                    "sensor_gain": float(gain_at(self.gains[b], self.drifts[b], t0)),
                    "iri_m_per_km": self._pass_iri(bus, t0, float(pp.length_m[j]))})
        return rows

    def _pass_iri(self, bus: BusPlan, t_enter_s: float, length_m: float) -> float:
        """The pass's true IRI: the golden car continuously along the bus's own road (truth.path_iri)."""
        s_in = float(bus.profile.at(np.array([t_enter_s]))[0][0])
        return _truth.path_iri(lambda s: self.path_elevation(bus.itinerary, s), s_in, s_in + length_m)

    def path_elevation(self, it: Itinerary, s: np.ndarray) -> np.ndarray:
        """Hidden road elevation at itinerary distances s (non-decreasing; sections joined as driven)."""
        k, c = it.locate(s)
        z = np.empty(s.shape)
        bounds = np.flatnonzero(np.diff(k)) + 1
        for a, b in zip(np.r_[0, bounds], np.r_[bounds, k.size]):
            sec = self.network.sections[it.pieces[k[a]].section_id]
            surf = self.surface.section(sec.section_id, sec.length_m)
            z[a:b] = np.interp(c[a:b], np.arange(surf.elev_m.size) * surf.dx_m, surf.elev_m)
        return z

    def segment_rows(self, passes: list[dict] | None = None) -> list[dict]:
        passes = self.pass_rows() if passes is None else passes
        by_seg: dict[str, list[dict]] = {}
        for r in passes:
            if not r["flags"]:
                by_seg.setdefault(r["segment_id"], []).append(r)
        touched: dict[str, list] = {}
        for bus in self.buses:
            for pc in bus.itinerary.pieces:
                touched.setdefault(pc.section_id, [])
        rows = []
        for sid in sorted({r["section_id"] for r in passes} | set()):
            sec = self.network.sections[sid]
            surf = self.surface.section(sid, sec.length_m)
            iri = _truth.segment_iri(surf.elev_m, surf.dx_m, [(g.chainage_from_m, g.chainage_to_m) for g in sec.segments])
            for g, run in zip(sec.segments, iri):
                ps = by_seg.get(g.segment_id, [])
                # the true IRI: the median pass's continuous run along its road (docs/simulator.md)
                path = np.array([r["iri_m_per_km"] for r in ps], float)
                path = path[np.isfinite(path)]
                val = float(np.median(path)) if path.size else run
                bri = np.array([r["bri_m_s2"] for r in ps])
                spd = np.array([r["speed_kmh"] for r in ps])
                defects = [d for d in surf.defects if g.chainage_from_m <= d["at_m"] < g.chainage_to_m]
                rows.append({"segment_id": g.segment_id, "section_id": sid, "road_class": sec.road_class,
                             "chainage_from_m": g.chainage_from_m, "chainage_to_m": g.chainage_to_m,
                             "length_m": g.length_m, "iso_class": surf.iso_class, "gd_n0_m3": surf.gd_n0_m3,
                             "iri_m_per_km": val, "n_passes": len(ps),
                             "bri_mean_m_s2": float(bri.mean()) if bri.size else float("nan"),
                             "bri_sd_m_s2": float(bri.std()) if bri.size > 1 else float("nan"),
                             "speed_mean_kmh": float(spd.mean()) if spd.size else float("nan"),
                             "n_defects": len(defects), "waviness": surf.waviness, "iri_section_run_m_per_km": run})
        return rows

    def _bus_truth(self, i: int) -> dict:
        """The bus's sensor and its true model (docs/simulator.md, "buses.csv"): the quarter-bus
        columns are the rear corner + seat; front and geometry only for the half-bus."""
        d = self.drifts[i]
        row: dict = {"gain": self.gains[i], "drift_at_s": "" if d is None else d.at_s,
                     "drift_factor": "" if d is None else d.factor, "seat_model": self.params.seat_model}
        m: Any = self.bus_models[i] if self.bus_models is not None else self.params.quarter_bus
        for name, col in BUS_MODEL_COLUMNS:
            row[col] = getattr(m, name, "")
        row["faults"] = faults_text(tuple(self.params.faults), self.buses[i].bus_id)   # additive, last
        return row

    def write_truth(self, directory: str | Path) -> Path:
        """Write the ground truth. Runs the simulation first if it never ran; after a stopped run
        (``stop()``, SIGINT) it covers only the passes completed before the stop."""
        if getattr(self, "_acc", None) is None:
            self.run()
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        passes = self.pass_rows()
        segs = self.segment_rows(passes)
        _truth.write_csv(d / "passes.csv", passes, list(passes[0].keys()) if passes else ["bus_id"])
        _truth.write_csv(d / "segments.csv", segs, list(segs[0].keys()) if segs else ["segment_id"])
        secs = []
        for sid, s in sorted(self.surface.sections().items()):
            secs.append({"section_id": sid, "length_m": s.length_m, "iso_class": s.iso_class, "gd_n0_m3": s.gd_n0_m3,
                         "rough": int(s.rough), "defects": json_compact(s.defects), "waviness": s.waviness})
        _truth.write_csv(d / "sections.csv", secs, ["section_id", "length_m", "iso_class", "gd_n0_m3", "rough", "defects",
                                                    "waviness"])
        buses = [{"bus_id": b.bus_id, "route": b.route.name, "start_s": b.start_s, "clock_offset_s": b.clock.offset_s,
                  "clock_drift_ppm": b.clock.drift * 1e6, "accel_mps2": b.profile.accel_mps2, "brake_mps2": b.profile.brake_mps2,
                  "distance_m": float(b.profile.at(np.array([self.params.duration_s]))[0][0]),
                  "gps_fixes": int(b.gps.t_true_s.size), "gps_dropped": b.gps.n_dropped,
                  "gps_outliers": int(b.gps.outlier.sum()),
                  "stops": sum(1 for e in b.profile.events if e["kind"] == "stop"),
                  "signal_stops": sum(1 for e in b.profile.events if e["kind"] == "signal"),
                  **self._bus_truth(b.index)} for b in self.buses]
        _truth.write_csv(d / "buses.csv", buses, list(buses[0].keys()))
        _truth.write_json(d / "routes.json", {"routes": [r.to_dict() for r in self.routes],
                                              "buses": [{"bus_id": b.bus_id, "route": b.route.name, "start_s": b.start_s} for b in self.buses]})
        _truth.write_json(d / "params.json", {"format": "busride-sim-truth/1", "params": self.params.to_dict(),
                                              "time_scale": self.time_scale, "oversample": self.oversample,
                                              "complete": bool(getattr(self, "_complete", False)), "generated_s": self.generated_s,
                                              "network": {"name": self.network.name, "epsg": self.network.epsg,
                                                          "fingerprint": self.network.fingerprint,
                                                          "sections": len(self.network.sections)}})
        return d


def _without_layovers(track: GpsTrack, prof: SpeedProfile, trip_ends_s: np.ndarray) -> GpsTrack:
    """No fixes while a bus lays over at the terminus of a one-way route: the next trip starts at
    the route's start, so the position jumps there at departure. Like a receiver switched off at
    the terminus, the jump then spans the whole layover and stays physically possible (ingest
    rejects fixes that move faster than any bus).

    The window runs from the earlier to the later of (arrival at the layover stop, crossing of the
    trip end ``trip_ends_s``) and (departure, crossing): the speed profile stops the bus on its
    ``ds`` grid, a few cm before or after the exact trip end, so the jump onto the next trip happens
    at the *crossing*, not at the arrival or the departure. A window of arrival..departure alone
    kept the fix of the few cm crept before (or after) the crossing, and the GPS then jumped the
    whole distance between the termini in one second (issue 12)."""
    events = [e for e in prof.events if e["kind"] == "layover"]
    if not events:
        return track
    ends = np.asarray(trip_ends_s, float)
    t = track.t_true_s
    keep = np.ones(t.size, bool)
    for e in events:
        a, b = e["t_arrive_s"], e["t_arrive_s"] + e["dwell_s"]
        if ends.size:
            s_end = ends[np.argmin(np.abs(ends - e["s_m"]))]
            t_cross = float(_time_at(prof, np.array([s_end]))[0])
            if np.isfinite(t_cross):
                a, b = min(a, t_cross - 1e-6), max(b, t_cross)
        keep &= ~((t > a) & (t <= b))
    fields = {k: (v[keep] if isinstance(v, np.ndarray) and v.shape[:1] == t.shape else v) for k, v in vars(track).items()}
    fields["n_dropped"] = track.n_dropped + int((~keep).sum())
    return GpsTrack(**fields)


def json_compact(obj: object) -> str:
    import json
    return json.dumps(obj, separators=(",", ":"), default=_truth._default)


def _time_at(prof: SpeedProfile, s_q: np.ndarray) -> np.ndarray:
    """First true time the bus reaches distance s (∞ if never)."""
    i = np.searchsorted(prof.s, s_q, side="left")
    out = np.full(s_q.shape, np.inf)
    ok = i < prof.s.size
    i1 = np.clip(i, 1, prof.s.size - 1)
    s0, s1 = prof.s[i1 - 1], prof.s[i1]
    t0, t1 = prof.t[i1 - 1], prof.t[i1]
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(s1 > s0, (s_q - s0) / (s1 - s0), 1.0)
    out[ok] = (t0 + np.clip(f, 0, 1) * (t1 - t0))[ok]
    out[s_q <= prof.s[0]] = prof.t[0]
    return out
