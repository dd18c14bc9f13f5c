"""``busride ingest`` and ``busride replay``."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

from busride.app.config import PipelineSection
from busride.cli.options import ESTIMATOR_CHOICES, add_fleet
from busride.cli.zenoh_args import add_zenoh_security_args, security_from_args
from busride.core.errors import UserError
from busride.core.signals import StopRequested, StopSignals
from busride.core.timeparse import parse_utc_ns

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    _register_ingest(subparsers)
    _register_replay(subparsers)


# ------------------------------------------------------------------------------------------ ingest

def _register_ingest(subparsers) -> None:
    p = subparsers.add_parser(
        "ingest", help="subscribe to a fleet over Zenoh: validate, dedupe, archive to MCAP, confirm to the buses",
        description="Subscribe to a fleet's key space (or a shard), validate every sample, quarantine bad input with a "
                    "reason, dedupe re-sent data on (bus, stream, seq), archive the received bytes unchanged to rotating "
                    "MCAP files, and confirm to each bus what is durable (flushed + fsynced). Stops cleanly on "
                    "SIGINT/SIGTERM (final flush, acks, MCAP summary). On start-up, unfinished archive files are "
                    "recovered and dedupe state is restored (docs/ingest.md).",
    )
    net = p.add_argument_group("network (one of)")
    net.add_argument("--connect", nargs="+", metavar="ENDPOINT", default=[], help="Zenoh router endpoint(s) to connect to, e.g. tcp/127.0.0.1:7447")
    net.add_argument("--listen", nargs="+", metavar="ENDPOINT", default=[], help="listen as a Zenoh peer on these endpoints instead (buses connect to us)")
    add_fleet(p)
    p.add_argument("--shard", metavar="KEYEXPR", help="subscribe to this key expression instead (a shard of the fleet, e.g. 'busride/v1/city/depot1-*/**')")
    p.add_argument("--archive", required=True, metavar="DIR", help="directory for the MCAP archive files")
    p.add_argument("--state", metavar="DIR", help="directory for the dedupe state file (default: DIR/.ingest-state of --archive)")
    p.add_argument("--rotate-s", type=float, default=3600.0, metavar="S", help="start a new archive file after this many seconds (default: 3600)")
    p.add_argument("--rotate-mb", type=float, default=256.0, metavar="MB", help="start a new archive file once it reaches this size in MB (default: 256)")
    p.add_argument("--chunk-kib", type=int, default=128, metavar="KIB", help="MCAP chunk size in KiB (default: 128)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd", help="chunk compression (default: zstd)")
    p.add_argument("--flush-s", type=float, default=0.5, metavar="S", help="durable flush + ack period in seconds (default: 0.5)")
    p.add_argument("--gap-timeout-s", type=float, default=60.0, metavar="S", help="declare a seq hole a gap after this many seconds unfilled (default: 60)")
    p.add_argument("--start-hold-s", type=float, default=2.0, metavar="S", help="hold a never-seen stream this long to start it at its lowest seq (default: 2)")
    p.add_argument("--max-past-s", type=float, default=30 * 86400.0, metavar="S", help="reject event times older than this vs the ingest clock (default: 30 days)")
    p.add_argument("--max-future-s", type=float, default=300.0, metavar="S", help="reject event times further ahead than this (default: 300 s)")
    p.add_argument("--plain-subscriber", action="store_true", help="use a plain Zenoh subscriber instead of the advanced one (no history/recovery)")
    p.add_argument("--stats-s", type=float, default=10.0, metavar="S", help="log counters every this many seconds (0: never; default: 10)")
    p.add_argument("--ingest-id", default="ingest", metavar="NAME", help="name put in acks (default: 'ingest')")
    p.add_argument("--roster", metavar="ROSTER.toml",
                   help="the fleet roster (docs/security.md): only its buses get stream state, acks and gaps; any other bus id is "
                        "quarantined 'unknown_bus' under one rate limit (docs/ingest.md)")
    p.add_argument("--max-message-bytes", type=int, default=256 * 1024, metavar="N",
                   help="refuse payloads above N bytes before decoding ('oversized'; the quarantine keeps 4 KiB + sha256 + length); "
                        "Zenoh's own limit on ingest's session is max(1 MiB, N + 64 KiB) (default: 262144)")
    add_zenoh_security_args(p)
    p.set_defaults(func=_cmd_ingest)


def _cmd_ingest(args: argparse.Namespace) -> int:
    from busride import wire
    from busride.ingest.service import IngestService
    from busride.ingest.validate import Limits
    from busride.ingest.zconf import open_session
    from busride.storage.archive import ArchiveBusy, ArchiveWriter

    try:
        wire.check_chunk(args.fleet, "fleet")
    except ValueError as exc:
        raise UserError(f"--fleet: {exc}") from None
    for name in ("rotate_s", "rotate_mb", "flush_s", "gap_timeout_s"):
        if getattr(args, name) <= 0:
            raise UserError(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    key_expr = args.shard or wire.fleet_expr(args.fleet)
    if args.max_message_bytes < 1024:
        raise UserError(f"--max-message-bytes must be at least 1024, got {args.max_message_bytes}")
    roster = None
    if args.roster:
        from busride.ingest.roster import roster_buses

        roster = roster_buses(args.roster, args.fleet)
    from busride.core.zenoh_config import DEFAULT_MAX_MESSAGE_BYTES

    # The stop handlers come first: a SIGTERM while the archive or the Zenoh session opens is a clean
    # stop (exit 143, nothing half-written), not the default action's kill.
    with StopSignals() as stop:  # SIGTERM/SIGINT: leave the loop, then stop cleanly
        try:
            archive = ArchiveWriter(args.archive, rotate_s=args.rotate_s, rotate_mb=args.rotate_mb, chunk_size=args.chunk_kib * 1024,
                                    compression=args.compression)
        except ArchiveBusy as exc:
            raise UserError(f"--archive {exc}") from None
        except OSError as exc:
            raise UserError(f"--archive {args.archive}: {exc.strerror or exc}") from None
        for rep in archive.recovered:
            print(f"busride ingest: {rep.line()}", file=sys.stderr)
        try:
            session = open_session(args.connect, args.listen, security_from_args(args),
                                   max_message_bytes=max(DEFAULT_MAX_MESSAGE_BYTES, args.max_message_bytes + 64 * 1024))
        except BaseException:
            archive.close()
            raise
        limits = Limits(max_past_s=args.max_past_s, max_future_s=args.max_future_s, max_payload_bytes=args.max_message_bytes)
        svc = IngestService(session, key_expr, archive, state_dir=args.state, limits=limits, flush_interval_s=args.flush_s,
                            gap_timeout_s=args.gap_timeout_s, start_hold_s=args.start_hold_s, advanced=not args.plain_subscriber,
                            ingest_id=args.ingest_id, roster=roster)
        svc.start()
        print(f"busride ingest: subscribed to {key_expr}, archiving to {args.archive}", file=sys.stderr, flush=True)
        last_stats = time.monotonic()
        try:
            while not stop.wait(0.2):
                if args.stats_s and time.monotonic() - last_stats >= args.stats_s:
                    last_stats = time.monotonic()
                    log.info("stats %s", json.dumps(svc.stats()))
        finally:
            svc.stop()
            session.close()
    print(f"busride ingest: stopped cleanly: {json.dumps(svc.stats())}", file=sys.stderr, flush=True)
    return 0


# ------------------------------------------------------------------------------------------ replay

def _register_replay(subparsers) -> None:
    p = subparsers.add_parser(
        "replay", help="replay MCAP archives in event-time order: list them, or publish them back over Zenoh",
        description="Read archive files in event-time order (deterministic) and either list what they hold (default) or, "
                    "with --publish, put the archived payloads back on their original Zenoh keys with their attachment "
                    "headers rebuilt, paced by event time (--time-scale; 0 = as fast as possible).",
    )
    p.add_argument("paths", nargs="+", metavar="FILE|DIR", help="MCAP files or directories of *.mcap")
    p.add_argument("--publish", action="store_true", help="publish over Zenoh (needs --connect or --listen)")
    p.add_argument("--connect", nargs="+", metavar="ENDPOINT", default=[], help="Zenoh router endpoint(s) to publish through, e.g. tcp/127.0.0.1:7447")
    p.add_argument("--listen", nargs="+", metavar="ENDPOINT", default=[], help="listen as a peer instead")
    p.add_argument("--time-scale", type=float, default=1.0, metavar="X",
                   help="with --publish: pacing on event time: 1 = real time, 10 = ten times faster, 0 = as fast as possible")
    p.add_argument("--from", dest="from_", metavar="T", help="only event times >= T (ISO 8601, no offset = UTC; or unix seconds; or ns if ≥ 1e15)")
    p.add_argument("--to", metavar="T", help="only event times < T (same forms as --from)")
    p.add_argument("--bus", nargs="+", metavar="B", help="only these buses")
    p.add_argument("--stream", nargs="+", choices=("accel", "gps", "status"), default=["accel", "gps"],
                   help="streams to replay (default: accel gps)")
    p.add_argument("--format", choices=("text", "jsonl"), default="text", help="listing format when not publishing")
    p.add_argument("--wait-s", type=float, default=1.0, metavar="S", help="with --publish: seconds to wait for subscribers before sending")
    p.add_argument("--linger-s", type=float, default=1.0, metavar="S", help="with --publish: seconds to keep the session open after the last put")
    add_zenoh_security_args(p)
    pipe = p.add_argument_group("re-process through the pipeline in-process (--pipeline)")
    pipe.add_argument("--pipeline", action="store_true",
                      help="feed the archived messages to the pipeline and write a segment store (same result as live)")
    pipe.add_argument("--network", metavar="NET", help="with --pipeline: the NET file the live run used")
    pipe.add_argument("--store", metavar="DB", help="with --pipeline: segment store to write: a new SQLite file, or a postgresql:// URL of a database without passes")
    pipe.add_argument("--calibration", metavar="FILE",
                      help="with --pipeline: calibration table JSON, e.g. from busride calibrate (default: the paper's Table 8; "
                           "docs/calibration.md)")
    pipe.add_argument("--map-out", metavar="DIR", help="with --pipeline: also write the map (GeoJSON + HTML) here")
    live = PipelineSection()  # the defaults of a live run's [pipeline]
    pipe.add_argument("--estimator", choices=ESTIMATOR_CHOICES, default=live.estimator,
                      help="with --pipeline: IRI per pass for the map, as the live run's [pipeline] estimator (docs/estimators.md)")
    pipe.add_argument("--sensor-noise-m-s2", type=float, default=live.sensor_noise_m_s2, metavar="SIGMA",
                      help="with --pipeline: the seat sensor's white-noise RMS, as [pipeline] sensor_noise_m_s2")
    pipe.add_argument("--seat-ahead-m", type=float, default=live.seat_ahead_m, metavar="M",
                      help="with --pipeline: the sensor's distance ahead of the rear axle, as [pipeline] seat_ahead_m "
                           "(a realistic demo: its summary.json 'pipeline')")
    pipe.add_argument("--wheelbase-m", type=float, default=live.wheelbase_m, metavar="M",
                      help="with --pipeline: the buses' wheelbase, as [pipeline] wheelbase_m (needed when --seat-ahead-m > 0)")
    pipe.add_argument("--no-fleet-gains", action="store_true",
                      help="with --pipeline: skip the fleet cross-calibration at the end (per-bus gains, drift alarms; "
                           "docs/calibration.md)")
    pipe.add_argument("--survey", metavar="SURVEY.csv",
                      help="with --pipeline: anchor the fleet cross-calibration to this profiler survey, as busride calibrate "
                           "fleet --survey (a demo run with --survey-segments: its survey.csv)")
    p.set_defaults(func=_cmd_replay)


def _busride_archives(files: list) -> list:
    """The files that are busride archives; each other one named on stderr with what it is
    (``x.mcap: not a busride archive (channels: /foo [ros1msg])``). None left: a UserError (exit 2)."""
    from busride.storage.archive.scan import probe

    try:
        kinds = [probe(p) for p in files]
    except OSError as exc:
        raise UserError(f"{exc.filename}: cannot read ({exc.strerror})") from None
    foreign = [k for k in kinds if not k.is_archive]
    if len(foreign) == len(kinds):
        if len(foreign) == 1:
            raise UserError(foreign[0].line())
        for k in foreign:
            print(f"busride replay: {k.line()}", file=sys.stderr)
        raise UserError(f"none of the {len(foreign)} files is a busride archive")
    for k in foreign:
        print(f"busride replay: {k.line()}; skipped", file=sys.stderr)
    return [k.path for k in kinds if k.is_archive]


def _cmd_replay(args: argparse.Namespace) -> int:
    from busride.ingest.replay import ReplayFilter, iter_replay, publish_replay
    from busride.storage.archive import expand_paths

    try:
        files = expand_paths(args.paths)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    if not files:
        raise UserError(f"{', '.join(args.paths)}: no *.mcap files found")
    files = _busride_archives(files)
    if not args.time_scale >= 0:
        raise UserError(f"--time-scale must be >= 0 (0 = as fast as possible), got {args.time_scale}")
    f = ReplayFilter(from_ns=parse_utc_ns(args.from_, "--from") if args.from_ else None,
                     to_ns=parse_utc_ns(args.to, "--to") if args.to else None, buses=args.bus, streams=args.stream)
    if args.pipeline:
        if args.publish:
            raise UserError("--pipeline and --publish are alternatives: re-process in-process, or publish over Zenoh")
        from busride.app.reprocess import run_replay_pipeline  # wiring lives in busride, not in ingest

        return run_replay_pipeline(args, files, f)
    if args.publish:
        from busride.ingest.zconf import open_session

        # SIGINT/SIGTERM: stop publishing (nothing durable is written here), close the session, exit 130/143.
        # The handlers go in before the session opens: a signal during the open is a stop too.
        with StopSignals() as stop:
            session = None
            try:
                with stop.interruptible():
                    session = open_session(args.connect, args.listen, security_from_args(args))
                    stop.sleep(args.wait_s)
                    n = publish_replay(session, files, f, speed=args.time_scale or None, progress=sys.stderr.isatty(),
                                       sleep=stop.sleep)
                    stop.sleep(args.linger_s)  # closing a session drops what is still queued for the link
            except StopRequested:
                pass
            finally:
                stop.ignore_further()
                if session is not None:
                    session.close()
        if stop.signal_name:
            print(f"busride replay: stopped by {stop.signal_name} before the end", file=sys.stderr)
            return _signal_exit(stop.signal_name)
        print(f"busride replay: published {n} messages", file=sys.stderr)
        return 0
    if args.publish is False and (args.connect or args.listen):
        raise UserError("--connect/--listen only make sense with --publish")
    out = sys.stdout
    n = 0
    with StopSignals() as stop:  # SIGINT/SIGTERM: stop listing (read-only), say so, exit 130/143
        for d in iter_replay(files, f):
            if stop.is_set():
                break
            n += 1
            if args.format == "jsonl":
                out.write(json.dumps({"key": d.key, "seq": d.seq, "t_ns": d.t_ns, "bytes": len(d.payload)}) + "\n")
            else:
                out.write(f"{d.t_ns}  {d.bus}  {d.stream:6s}  seq {d.seq}  {len(d.payload)} B\n")
    if stop.signal_name:
        print(f"busride replay: stopped by {stop.signal_name} after {n} messages", file=sys.stderr)
        return _signal_exit(stop.signal_name)
    print(f"busride replay: {n} messages", file=sys.stderr)
    return 0


def _signal_exit(name: str) -> int:
    """An interrupted batch command exits 128 + the signal number (130 SIGINT, 143 SIGTERM), after cleanup."""
    import signal

    return 128 + signal.Signals[name].value
