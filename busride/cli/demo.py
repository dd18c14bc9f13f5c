"""`busride demo`: the whole system end to end on embedded defaults (README's first command)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from busride.cli.options import ESTIMATOR_CHOICES
from busride.cli.sim_options import add_scenario_options, scenario_args
from busride.cli.zenoh_args import add_zenoh_security_args
from busride.core.errors import UserError
from busride.core.timeparse import parse_utc_ns


DEFAULT_DURATION_S = 1200.0
#: The realistic city runs longer: its drifting bus steps at half-time, and the drift alarm needs its
#: first 50 passes as a reference and some after the step (≈ 80 passes per bus per 1200 s in the demo).
REALISTIC_DURATION_S = 3600.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo", help="run the whole system end to end on embedded Singapore data (start here)",
        description=(
            "Start an in-process Zenoh router, a simulated fleet on real LTA bus routes over the real Serangoon "
            "Gardens OSM extract, ingest with the MCAP archive, the pipeline (W_k, map matching, 100 m passes, "
            "BRI, IRI) and the segment store; run the simulated span faster than real time; then write the map "
            "(GeoJSON + offline HTML), the maintenance priorities, and an accuracy report against the "
            "simulator's ground truth — all into one output folder."))
    p.add_argument("--out", default="busride-out", metavar="DIR", help="output folder (its demo files are replaced)")
    p.add_argument("--buses", type=int, default=16, metavar="N", help="simulated buses")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help=f"simulated seconds per bus (default: {DEFAULT_DURATION_S:.0f}; {REALISTIC_DURATION_S:.0f} with "
                        "--scenario realistic: a drifting bus needs passes before and after its step)")
    p.add_argument("--seed", type=int, default=1, metavar="N", help="random seed (same seed → same city, same fleet)")
    p.add_argument("--rate", type=float, default=750.0, metavar="HZ", help="seat accelerometer rate")
    p.add_argument("--start", metavar="T", help="UTC time of simulated t=0, ISO 8601 (2026-12-01T08:00:00Z; no offset = UTC) "
                   "or unix seconds, rounded down to the second (default: just before now, so that ingest's clock "
                   "window accepts it)")
    p.add_argument("--calibration-profiles", type=int, default=60, metavar="N",
                   help="generated profiles for the model-derived calibration table")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_scenario_options(p)
    p.add_argument("--no-fleet-gains", action="store_true",
                   help="skip the fleet cross-calibration at the end (per-bus gains and drift alarms; docs/calibration.md)")
    p.add_argument("--survey-segments", type=int, default=0, metavar="N",
                   help="a simulated profiler survey of N segments (≥ 80 m) per group of buses linked by shared segments "
                        "anchors the fleet gains (survey.csv; busride calibrate fleet --survey); those segments are left "
                        "out of the accuracy rows (default: 0, each group anchored to its median bus; docs/calibration.md)")
    add_zenoh_security_args(p)
    p.add_argument("--store", metavar="DB", default=None,
                   help="segment store: a postgresql:// URL of an empty database (default: OUT/segments.sqlite; "
                        "the password comes from PGPASSFILE/PGPASSWORD, never the URL: docs/deploy.md)")
    p.add_argument("--estimator", choices=ESTIMATOR_CHOICES, default=ESTIMATOR_CHOICES[0],
                   help="the map's IRI per pass: profile reconstruction or the paper's ratio BRI/b1(v) (both are stored "
                        "and in accuracy.txt; default: reconstruction; docs/estimators.md)")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    import logging

    from busride.app.demo import DemoOptions, run_demo

    if not args.verbose:  # the demo prints its own story; component INFO lines only with -v
        logging.getLogger().setLevel(logging.WARNING)
        # ingest's per-message quarantine warnings are summed up in the demo's own report
        logging.getLogger("busride.ingest.service").setLevel(logging.ERROR)

    if args.buses < 1:
        raise UserError(f"--buses must be ≥ 1, got {args.buses}")
    if args.duration is None:
        args.duration = REALISTIC_DURATION_S if args.scenario == "realistic" else DEFAULT_DURATION_S
    if not args.duration > 0:
        raise UserError(f"--duration must be > 0 s, got {args.duration}")
    if args.calibration_profiles < 1:
        raise UserError(f"--calibration-profiles must be ≥ 1, got {args.calibration_profiles}")
    if args.survey_segments < 0 or (args.survey_segments and args.no_fleet_gains):
        raise UserError("--survey-segments must be ≥ 0, and anchors the fleet gains (not with --no-fleet-gains)")
    if args.identity:
        raise UserError("demo: --certs DIR uses the identities router, ingest and sim of DIR; no --identity")
    scenario = scenario_args(args, args.buses, args.duration)
    start_ns = None
    if args.start:  # whole seconds: simulated t=0 on a second boundary, as before
        start_ns = parse_utc_ns(args.start, "--start") // 10**9 * 10**9
    opts = DemoOptions(out_dir=Path(args.out), buses=args.buses, duration_s=args.duration, seed=args.seed,
                       rate_hz=args.rate, start_ns=start_ns, calibration_profiles=args.calibration_profiles,
                       progress=not args.no_progress and sys.stderr.isatty(), zenoh_config=args.zenoh_config, certs=args.certs,
                       store=args.store, scenario=scenario["scenario"],
                       sensor_gain_spread=scenario["sensor_gain_spread"], drifts=scenario["drifts"], faults=scenario["faults"],
                       fleet_gains=not args.no_fleet_gains, survey_segments=args.survey_segments,
                       estimator=args.estimator)
    from busride.core.signals import StopSignals

    try:
        # SIGINT/SIGTERM never raise mid-write: the demo ends its simulation, then writes every output
        # for what it has, marked partial, and exits 128 + the signal (130 / 143), as an interrupted batch job
        with StopSignals() as stop:
            result = run_demo(opts, stop=stop)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if result.stopped_by:
        import signal

        return 128 + signal.Signals[result.stopped_by].value
    return 0
