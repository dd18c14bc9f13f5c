"""Re-process archives through the pipeline in-process (`busride replay … --pipeline`).

The archive holds the received wire bytes unchanged, so feeding its messages (event-time order,
the same decoder, the same typed records as live ingest hands on, in batches as the live hand-off
does) through a fresh `PipelineStage` reproduces the live segment store and map.
This module is wiring: ingest's replay reader on one side, the pipeline on the other.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Iterable, Mapping

#: Records handed to the stage per call, in event-time order: one W_k call for all buses' blocks and one
#: matcher push per batch, as the live hand-off does (busride/app/handoff.py); the passes are the same
#: whatever the batching (tests/app/test_reprocess.py), the replay ≈ twice as fast as one by one.
REPLAY_BATCH = 2000


def reprocess(files: Iterable[Path], filters: Any, network: Any, calibration_tables: Mapping[str, Any], store_path: Path | str,
              progress: bool = True, stop: Any = None, fleet_gains: bool = True,
              estimator_settings: Mapping[str, Any] | None = None,
              survey: Mapping[str, float] | None = None) -> dict[str, Any]:
    """``stop`` (a `StopSignals`): once set, stop reading; what was read is processed and stored
    (the store is consistent), and the counts say ``stopped_by``. ``fleet_gains``: cross-calibrate the
    buses at the end and recompute the map with their gains, as `busride demo` and the `busride run`
    aggregator do (docs/calibration.md), so a replay's store equals the live one. ``estimator_settings``:
    the live run's ``estimator``, ``noise_m_s2``, ``seat_ahead_m``, ``wheelbase_m`` (`PipelineStage`'s
    keywords; default: the stage's defaults)."""
    from tqdm import tqdm

    from busride.ingest.replay import iter_replay
    from busride.pipeline.passes.stage import PipelineStage
    from busride.storage.segments import open_store

    store = open_store(store_path)
    try:
        stage = PipelineStage(network, calibration_tables, store, **dict(estimator_settings or {}))
        n = 0
        stopped_by = None
        batch: list[Any] = []
        for d in tqdm(iter_replay(list(files), filters), desc="replay → pipeline", unit="msg", file=sys.stderr,
                      disable=not progress):
            if stop is not None and stop.is_set():
                stopped_by = stop.signal_name
                break
            batch.append(d.record)  # the typed record, as live ingest hands it on
            n += 1
            if len(batch) >= REPLAY_BATCH:
                stage.on_messages(batch)
                batch = []
        if batch:
            stage.on_messages(batch)
        stage.flush()
        alarms: list[str] = []
        if fleet_gains:
            from busride.pipeline.passes.fleet import calibrate_fleet
            alarms = calibrate_fleet(store, stage.summarizer, reference=survey).alarms
        return {"messages": n, "passes": store.pass_count(), "stopped_by": stopped_by, "drift_alarms": alarms}
    finally:
        store.close()


def run_replay_pipeline(args: Any, files: list[Path], filters: Any) -> int:
    """The CLI side of `busride replay --pipeline` (checks options, loads inputs, writes outputs)."""
    from busride.core.errors import UserError

    if not args.network or not args.store:
        raise UserError("--pipeline needs --network NET and --store DB")
    from busride.storage.segments import is_database_url, open_store, store_label

    store_path: Path | str = args.store if is_database_url(args.store) else Path(args.store)
    if isinstance(store_path, Path) and store_path.exists():
        raise UserError(f"--store {store_path}: already exists; re-processing writes a fresh store")
    if isinstance(store_path, str):
        with open_store(store_path) as st:
            if st.pass_count():
                raise UserError(f"--store {store_label(store_path)}: already holds passes; re-processing writes a fresh store")
    from busride.pipeline.network import open_network
    from busride.pipeline.science.calibration import PAPER_TABLE8, load_calibration

    try:
        network = open_network(args.network)
    except ValueError as exc:
        raise UserError(f"--network {exc}") from None
    table = PAPER_TABLE8
    if args.calibration:
        try:
            table = load_calibration(args.calibration)
        except ValueError as exc:
            raise UserError(f"--calibration {exc}") from None
    from busride.app.config import estimator_settings_problem

    problem = estimator_settings_problem(args.estimator, args.sensor_noise_m_s2, args.seat_ahead_m, args.wheelbase_m,
                                         {"sensor_noise_m_s2": "--sensor-noise-m-s2", "seat_ahead_m": "--seat-ahead-m",
                                          "wheelbase_m": "--wheelbase-m", "estimator": "--estimator"})
    if problem:
        raise UserError(problem)
    survey = None
    if getattr(args, "survey", None):
        if getattr(args, "no_fleet_gains", False):
            raise UserError("--survey anchors the fleet cross-calibration: not with --no-fleet-gains")
        from busride.core.csvinput import read_survey
        survey = read_survey(args.survey)
    settings = {"estimator": args.estimator, "noise_m_s2": args.sensor_noise_m_s2, "seat_ahead_m": args.seat_ahead_m,
                "wheelbase_m": args.wheelbase_m}
    from busride.core.signals import StopSignals

    with StopSignals() as stop:  # SIGINT/SIGTERM: stop reading; the store and map are written for what was read
        counts = reprocess(files, filters, network, {"default": table}, store_path, progress=sys.stderr.isatty(), stop=stop,
                           fleet_gains=not getattr(args, "no_fleet_gains", False), estimator_settings=settings,
                           survey=survey)
        stop.ignore_further()
    if args.map_out:
        from busride.pipeline.passes.mapping import write_map
        with open_store(store_path) as store:
            write_map(store, args.map_out)
    print(f"busride replay: {counts['messages']} messages → {counts['passes']} passes in {store_label(store_path)}", file=sys.stderr)
    if counts["stopped_by"]:
        import signal

        print(f"busride replay: PARTIAL: stopped by {counts['stopped_by']}; the store and map cover the messages above",
              file=sys.stderr)
        return 128 + signal.Signals[counts["stopped_by"]].value
    return 0
