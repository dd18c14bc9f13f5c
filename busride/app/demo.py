"""The main job on embedded defaults: the whole system in one process, on real Singapore data.

One in-process Zenoh router on a free loopback port; a simulated fleet on real LTA bus routes over
the real Serangoon Gardens OSM extract, published through the edge publisher (spool, sequence
numbers, confirmations); ingest with the MCAP archive; the pipeline (W_k, map matching, 100 m
passes, BRI, IRI) and the segment store; then the map, the priority export and an accuracy report
against the simulator's ground truth. Every stage is the production code, wired here in one
process (docs/architecture.md); `busride run` wires the same stages across processes.

Event times: the simulated clock starts shortly before now (or at ``--start``), because ingest
rejects data from far outside its clock window — as it must for a live fleet.
"""

from __future__ import annotations

import json
import logging
import shutil
import socket
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

log = logging.getLogger("busride.app.demo")

DATA = Path(__file__).resolve().parents[1] / "data" / "singapore"
OSM = DATA / "serangoon_gardens_roads_overpass_2019-06-23.json"
ROUTES_DIR = DATA / "routes"
STOPS = DATA / "stops_in_bbox.json"
FLEET = "sg"
# The demo's outputs; a re-run replaces exactly these (nothing else in --out is touched).
OUTPUTS = ("archive", "state", "spool", "truth", "map", "segments.sqlite", "segments.sqlite-wal", "segments.sqlite-shm",
           "calibration.json", "priorities.csv", "priorities.geojson", "passes.csv", "accuracy.json", "accuracy.txt",
           "network.net", "summary.json", "survey.csv")


@dataclass
class DemoOptions:
    out_dir: Path = Path("busride-out")
    buses: int = 16
    duration_s: float = 1200.0
    seed: int = 1
    rate_hz: float = 750.0
    start_ns: int | None = None            # bus clock at t = 0 (default: now − duration − 2 min)
    calibration_profiles: int = 60
    progress: bool = True
    zenoh_config: str | None = None        # a Zenoh JSON5 config under every internal session
    certs: str | None = None               # mTLS + roster ACL on loopback: DIR/{router,ingest,sim}.pem (docs/security.md)
    store: str | None = None               # a postgresql:// URL (default: OUT/segments.sqlite)
    scenario: str = "default"              # the simulated city: default | realistic (docs/simulator.md)
    sensor_gain_spread: float | None = None   # None: the scenario's (0, or 0.10 realistic)
    drifts: tuple | None = None            # busride.edge.sim.sensor.Drift steps; None: the scenario's
    faults: tuple | None = None            # busride.edge.sim.faults.Fault: injected sensor faults
    fleet_gains: bool = True               # cross-calibrate the buses at the end (docs/calibration.md)
    survey_segments: int = 0               # a simulated profiler survey of N segments per group of buses anchors the gains
    estimator: str = "reconstruction"      # the map's IRI per pass (docs/estimators.md); both are stored


@dataclass
class DemoResult:
    out_dir: Path
    files: dict[str, str]
    counts: dict[str, Any]
    accuracy: list[dict[str, Any]] = field(default_factory=list)
    stopped_by: str | None = None   # "SIGINT"/"SIGTERM": the run was cut short, the outputs are partial


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def prepare_out_dir(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUTS:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def load_demo_network():
    """The Serangoon Gardens road network with the LTA routes that cross it (embedded data)."""
    from busride.pipeline.network import load_network

    return load_network([OSM])


def demo_routes(network) -> list:
    from busride.edge.sim.paths import load_routes, read_stops

    files = sorted(str(p) for p in ROUTES_DIR.glob("*.geojson"))
    return load_routes(files, network, stops_lonlat=read_stops(str(STOPS)))


def model_calibration(opts: DemoOptions, road_params, seat_ahead_m: float = 0.0, wheelbase_m: float = 0.0) -> Any:
    """The model-derived BRI→IRI table for the simulated city's roads (same ISO 8608 population: class
    range, waviness or waviness range), for the bus type's seat position (the estimators'
    `seat_ahead_m` / `wheelbase_m`)."""
    from busride.pipeline.science.calibration_model import derive_model_table

    return derive_model_table(profiles=opts.calibration_profiles, length_m=500.0, class_range=road_params.class_range,
                              waviness=road_params.waviness, seed=opts.seed, seat_ahead_m=seat_ahead_m,
                              wheelbase_m=wheelbase_m, waviness_range=road_params.waviness_range)


def seat_geometry(seat_model: str) -> tuple[float, float]:
    """(seat_ahead_m, wheelbase_m) of the simulated bus type, as a deployment states its installation's:
    the half-bus's nominal geometry in the realistic city, 0/0 (over the rear axle) otherwise. One
    source for the model table and the reconstruction."""
    if seat_model == "half-bus":
        from busride.edge.sim.halfbus import HalfBusParams
        nominal = HalfBusParams()
        return nominal.seat_ahead_m, nominal.wheelbase_m
    return 0.0, 0.0


# Flow control: the simulator generates far faster than real time, ingest archives and confirms at
# its own pace. Keeping at most this many unconfirmed messages in flight stops the generator from
# overrunning ingest's queue (which would drop, count and rely on re-sends: correct, but then the
# live pipeline sees gaps that only the archive fills).
MAX_IN_FLIGHT = 3000


def _keep_pace(publisher, max_in_flight: int = MAX_IN_FLIGHT, timeout_s: float = 120.0, stop: Any = None) -> None:
    deadline = time.monotonic() + timeout_s
    while publisher.stats()["spool_entries"] > max_in_flight and time.monotonic() < deadline and not (stop and stop.is_set()):
        time.sleep(0.02)


def _demo_security(opts: DemoOptions, sim: Any):
    """(identity -> ZenohSecurity, access_control or None) for the demo's router and two clients."""
    from busride.core.zenoh_config import security_from

    def sec(identity: str):
        return security_from(opts.zenoh_config, opts.certs, identity if opts.certs else None)

    if not opts.certs:
        return sec, None
    from busride.edge.acl import access_control
    from busride.wire.roster import roster_from_dict

    buses = [f"{sim.params.bus_prefix}{i:03d}" for i in range(sim.params.n_buses)] if not sim.params.bus_ids else list(sim.params.bus_ids)
    roster = roster_from_dict({"fleet": FLEET, "buses": buses, "ingest": ["ingest"], "simulators": ["sim"]}, "demo roster")
    return sec, access_control(roster)


def run_demo(opts: DemoOptions, say: Callable[[str], None] = print, stop: Any = None) -> DemoResult:
    """``stop``: a `busride.core.signals.StopSignals` (or anything with ``is_set()`` and
    ``signal_name``). Once set, the simulation ends after the record in hand; what was made is
    confirmed, archived and processed, and every output is written for it, marked partial."""
    import zenoh
    from tqdm import tqdm

    from busride import wire
    from busride.app import accuracy
    from busride.app.handoff import BatchedHandoff
    from busride.edge.publisher import FleetPublisher
    from busride.edge.router import Router
    from busride.edge.session import client_config
    from busride.edge.sim.fleet import FleetSim, SimParams
    from busride.edge.sim.network import from_pipeline_network
    from busride.edge.sim.scenario import apply_scenario
    from busride.ingest.service import IngestService
    from busride.pipeline.passes.export_formats import export_csv, export_geojson
    from busride.pipeline.passes.exports import columns, counts_about, measured_phrase, passes_rows, priorities, segment_counts
    from busride.pipeline.passes.mapping import write_map
    from busride.pipeline.passes.stage import PipelineStage
    from busride.storage.archive.writer import ArchiveWriter
    from busride.core.errors import UserError
    from busride.storage.segments import open_store, store_label

    out = Path(opts.out_dir)
    prepare_out_dir(out)
    store_spec = opts.store or str(out / "segments.sqlite")
    store = open_store(store_spec)  # first: a database that cannot be reached fails before the fleet runs
    if opts.store and store.pass_count():
        store.close()
        raise UserError(f"--store {store_label(store_spec)}: already holds passes; the demo writes a fresh store "
                        "(use an empty database)")
    t_start = time.monotonic()
    say(f"busride demo: {opts.buses} buses × {opts.duration_s:.0f} s simulated at {opts.rate_hz:g} Hz, seed {opts.seed} → {out}/")

    network = load_demo_network()
    network.save(out / "network.net")
    sim_net = from_pipeline_network(network)
    routes = demo_routes(sim_net)
    start_ns = opts.start_ns if opts.start_ns is not None else (time.time_ns() - int((opts.duration_s + 120) * 1e9)) // 10**9 * 10**9
    params = SimParams(n_buses=opts.buses, duration_s=opts.duration_s, seed=opts.seed, rate_hz=opts.rate_hz,
                       fleet=FLEET, epoch_ns=start_ns)
    params = apply_scenario(params, opts.scenario, sensor_gain_spread=opts.sensor_gain_spread, drifts=opts.drifts,
                            faults=opts.faults)
    sim = FleetSim(sim_net, routes, params=params, time_scale=0.0)
    say(f"  network: Serangoon Gardens OSM extract (© OpenStreetMap contributors, ODbL), {len(network.segments().seg_id)} segments; "
        f"routes: {', '.join(r.name for r in sim.routes)} (LTA DataMall)")
    if params.scenario != "default" or params.sensor_gain_spread or params.drifts:
        drift = ", ".join(d.to_text() for d in params.drifts) or "none"
        say(f"  scenario {params.scenario}: seat model {params.seat_model}, truth weighting {params.truth_weighting}, "
            f"sensor gains ±{params.sensor_gain_spread:.0%}, drift {drift} (truth/buses.csv)")
    if params.faults:   # injected sensor faults (docs/simulator.md §Faults)
        say(f"  sensor faults: {', '.join(f.to_text() for f in params.faults)} (truth/buses.csv faults)")

    seat_ahead_m, wheelbase_m = seat_geometry(params.seat_model)
    calibration = model_calibration(opts, params.road, seat_ahead_m, wheelbase_m)
    calibration.save(out / "calibration.json")
    say(f"  calibration: model-derived b1(v) = {', '.join(f'{b:.3f}' for b in calibration.b1)} at "
        f"{', '.join(f'{v:g}' for v in calibration.speeds_kmh)} km/h")

    sec, acl = _demo_security(opts, sim)
    endpoint = f"{'tls' if opts.certs else 'tcp'}/127.0.0.1:{_free_port()}"
    say(f"  zenoh: {endpoint}, mutual TLS and the roster's access control (identities router, ingest, sim)" if opts.certs else
        f"  zenoh: {endpoint}, plain TCP on loopback only (no TLS: nothing leaves this machine; --certs DIR or "
        "docs/security.md for a secure deployment)")
    # the estimators are told the simulated sensor's noise and where it sits on the bus type
    # (`seat_geometry`, the same numbers the model table was derived for); what the pipeline was told
    # goes into summary.json: `busride replay --pipeline` takes the same settings
    pipeline_settings = {"estimator": opts.estimator, "noise_m_s2": params.noise_mps2, "seat_ahead_m": seat_ahead_m,
                         "wheelbase_m": wheelbase_m}
    stage = PipelineStage(network, {"default": calibration}, store, **pipeline_settings)
    n_records = 0
    with Router([endpoint], security=sec("router"), acl=acl):
        with zenoh.open(client_config([endpoint], sec("ingest"))) as session:
            archive = ArchiveWriter(out / "archive")
            handoff = BatchedHandoff(stage)
            ingest = IngestService(session, wire.fleet_expr(FLEET), archive, on_message=handoff.on_message,
                                   on_gap=handoff.on_gap, state_dir=str(out / "state"))
            ingest.start()
            # fsync off: the simulated buses can regenerate everything from the seed; a real bus keeps it on
            publisher = FleetPublisher(client_config([endpoint], sec("sim")), FLEET, out / "spool", fsync=False)
            stopped_by: str | None = None
            try:
                total = opts.duration_s * opts.buses
                with tqdm(total=total, unit="bus-s", desc="fleet → ingest → pipeline", file=sys.stderr,
                          disable=not opts.progress, smoothing=0.05) as bar:
                    batch: list = []
                    done_bus_s = 0.0
                    for rec in sim.records():
                        if stop is not None and stop.is_set():
                            stopped_by = stop.signal_name  # SIGINT/SIGTERM: finish with what was made (partial)
                            break
                        batch.append(rec)
                        n_records += 1
                        if hasattr(rec, "samples"):
                            done_bus_s += len(rec.samples) / rec.rate_hz
                        if len(batch) >= 256:
                            publisher.publish_batch(batch)
                            batch.clear()
                            bar.update(done_bus_s - bar.n)
                            _keep_pace(publisher, stop=stop)
                    publisher.publish_batch(batch)
                    bar.update(total - bar.n)
                if stopped_by:
                    say(f"  stopped by {stopped_by} after {done_bus_s:.0f} of {total:.0f} simulated bus-s: finishing "
                        "with what was made (outputs marked partial)")
                say("  waiting for ingest to confirm everything durable …")
                confirm_s = 60 if stopped_by else 300  # a stop asked for: do not keep the user waiting long
                if not publisher.wait_confirmed(timeout=confirm_s):
                    log.error("not everything was confirmed within %d s: %s", confirm_s, publisher.stats())
            finally:
                publisher.close()
                ingest.stop()
                handoff.close()
    stage.flush()
    sim.write_truth(out / "truth")
    fleet = None
    survey: dict[str, float] = {}
    if opts.fleet_gains:  # as the run aggregator's cadence does: per-bus gains, drift alarms, map recomputed
        from busride.pipeline.passes.fleet import calibrate_fleet
        if opts.survey_segments > 0:   # the outside reference of each group of buses (profiler_survey)
            from busride.app.fleet_accuracy import bus_groups
            from busride.app.profiler_survey import simulate_survey, write_survey
            from busride.core.csvinput import read_survey
            write_survey(out / "survey.csv", simulate_survey(store, out / "truth", bus_groups(store), opts.survey_segments,
                                                             seed=opts.seed))
            survey = read_survey(str(out / "survey.csv"))   # what the file says: a replay with --survey gets the same
        fleet = calibrate_fleet(store, stage.summarizer, reference=survey or None)
        if opts.survey_segments > 0:
            by = sorted(b for b, how in fleet.anchored_by.items() if how == "reference")
            say(f"  profiler survey: {len(survey)} segments (survey.csv), the gains of {len(by)} buses anchored to it; "
                "those segments are left out of the accuracy rows")
    from busride.app.fleet_accuracy import fleet_report, format_fleet_report
    fleet_truth = fleet_report(store, out / "truth") if fleet is not None else None   # with the simulator's gain truth

    geojson_path, html_path = write_map(store, out / "map")
    rows = priorities(store)  # the exports of `busride export priorities|passes` (docs/exports.md)
    seg_counts = segment_counts(store)  # the one definition of measured/seen (exports, accuracy, here)
    (out / "priorities.csv").write_text(export_csv(rows, columns("priorities")), encoding="utf-8")
    (out / "priorities.geojson").write_text(export_geojson(rows, columns("priorities"), "priorities", counts_about(seg_counts)),
                                            encoding="utf-8")
    (out / "passes.csv").write_text(export_csv(passes_rows(store), columns("passes")), encoding="utf-8")

    # the same rows `busride accuracy --store … --truth … --calibration …` prints
    report_text, report_json, cmp = accuracy.accuracy_outputs(store, out / "truth", calibration, exclude=survey)
    if stopped_by:
        report_text = (f"PARTIAL: the demo was stopped by {stopped_by} after {done_bus_s:.0f} of {total:.0f} simulated "
                       "bus-s; these figures cover only the passes completed by then.\n\n" + report_text)
    (out / "accuracy.txt").write_text(report_text)
    (out / "accuracy.json").write_text(json.dumps(report_json, indent=2, allow_nan=True))
    usable = store.passes(usable_only=True)

    ing = ingest.stats()
    counts = {"records": n_records, "passes": store.pass_count(), "usable_passes": len(usable),
              "segments_measured": seg_counts["measured"], "segments_seen": seg_counts["seen"],
              "min_passes": seg_counts["min_passes"],
              "segments_compared": cmp["segments_compared"],
              "ingest": dict(ing["counters"], gaps=ing["gaps"], quarantined=ing["quarantined"]),
              "pipeline_errors": handoff.errors,
              "drift_alarms": list(fleet.alarms) if fleet else [],
              "fleet_vs_truth": fleet_truth,
              "wall_s": round(time.monotonic() - t_start, 1)}
    files = {"archive": str(out / "archive"), "store": store_label(store_spec), "map_html": str(html_path),
             "map_geojson": str(geojson_path), "priorities_csv": str(out / "priorities.csv"),
             "priorities_geojson": str(out / "priorities.geojson"), "passes_csv": str(out / "passes.csv"),
             "accuracy": str(out / "accuracy.txt"), "truth": str(out / "truth"), "calibration": str(out / "calibration.json")}
    store.close()
    result = DemoResult(out, files, counts, [{"estimator": k, **v} for k, v in cmp["estimators"].items()],
                        stopped_by=stopped_by)
    (out / "summary.json").write_text(json.dumps({"partial": bool(stopped_by), "stopped_by": stopped_by,
                                                  "options": {k: str(v) for k, v in asdict(opts).items()},
                                                  "pipeline": pipeline_settings,
                                                  "counts": counts, "files": files, "accuracy": result.accuracy},
                                                 indent=2, allow_nan=True))
    if ing["quarantined"]:
        why = ", ".join(f"{k}: {v}" for k, v in sorted(ing["quarantined"].items()))
        say(f"  ingest quarantined {sum(ing['quarantined'].values())} message(s) ({why}): kept with the reason in the "
            f"archive's quarantine channel, a gap for the pipeline (`busride archive info {out / 'archive'}`)")
    other_gaps = ing["gaps"] - sum(ing["quarantined"].values())
    if other_gaps > 0 or ing["counters"].get("queue_full"):
        say(f"WARNING: ingest recorded {other_gaps} gap(s) besides quarantine and dropped "
            f"{ing['counters'].get('queue_full', 0)} message(s) on a full queue (the buses re-send; see the log)")
    if handoff.errors:
        say(f"WARNING: the pipeline failed on {handoff.errors} batch(es) of input (see the log above); the archive has "
            f"everything: re-process with `busride replay {out / 'archive'} --pipeline …`")
    say("")
    if fleet is not None:
        g = [b.gain for b in fleet.buses if "few_shared_segments" not in b.health]
        say(f"fleet cross-calibration: {len(fleet.buses)} buses, gains {min(g, default=1):.3f}–{max(g, default=1):.3f}, "
            f"drift alarms: {', '.join(fleet.alarms) or 'none'} (`busride export buses --store {store_label(store_spec)}`)")
        if fleet_truth is not None:
            say(format_fleet_report(fleet_truth))
    say(report_text)
    say(f"done in {counts['wall_s']:.0f} s: {counts['passes']} passes ({counts['usable_passes']} usable), "
        f"{measured_phrase(seg_counts)}; accuracy compares every estimator on the same {counts['segments_compared']} "
        f"measured segments with a known true IRI; priorities.csv ranks the {len(rows)} measured")
    for name, path in files.items():
        say(f"  {name:<19} {path}")
    say(f"Open {html_path} in a browser; {out / 'archive'}/*.mcap in Foxglove; {geojson_path} in QGIS.")
    if stopped_by:
        say(f"PARTIAL: stopped by {stopped_by}; the outputs above cover {done_bus_s:.0f} of {total:.0f} simulated bus-s "
            "(summary.json \"partial\": true)")
    return result
