"""``busride accuracy``: a map (segment store) against the simulator's ground truth.

The same rows `busride demo` writes to accuracy.txt / accuracy.json, made by the same function
(busride.app.accuracy.accuracy_outputs), for a store built any other way: by `busride replay
--pipeline`, `busride run`, or a fleet run by hand (README, "A fleet over Zenoh, by hand").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from busride.cli.options import add_store
from busride.core.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "accuracy", help="compare a map (segment store) with the simulator's ground truth, as the demo does",
        description="Per-segment IRI error, rank correlation and LTA class agreement of a segment store's map against "
                    "the ground truth that busride fleet --truth (or busride demo) wrote, every estimator on the same "
                    "segments and the same passes (docs/estimators.md): reconstruction, ratio_model (the stored ratio, or "
                    "--calibration re-applied), ratio_table8 (the paper's field table) and oracle_true_bri (the simulator's "
                    "true BRI of the same passes through the map's table); strata by segment length and passes; the 90 % "
                    "interval's coverage. Only segments with at least the store's min_passes (or --min-passes) usable, "
                    "comparable passes and a known true IRI are compared; then the map as stored, for reference.")
    add_store(p)
    p.add_argument("--truth", required=True, metavar="DIR", help="ground-truth folder of busride fleet --truth (segments.csv, passes.csv)")
    p.add_argument("--calibration", metavar="FILE",
                   help="the calibration table JSON the map was made with: ratio_model and the oracle through it (default: "
                        "the b1 each stored pass was read with)")
    p.add_argument("--min-passes", type=int, default=None, metavar="N",
                   help="fewest usable passes for a segment to count as measured and be compared (default: the store's "
                        "own min_passes, the map's definition of measured)")
    p.add_argument("--survey", metavar="SURVEY.csv",
                   help="a profiler survey the fleet gains were anchored to (busride calibrate fleet --survey; the demo's "
                        "survey.csv): its segments are the reference, not compared")
    p.add_argument("--format", choices=("text", "json"), default="text",
                   help="output format: text = the demo's accuracy.txt, json = its accuracy.json")
    p.set_defaults(func=_cmd_accuracy)


def _cmd_accuracy(args: argparse.Namespace) -> int:
    from busride.app import accuracy
    from busride.pipeline.science.calibration import load_calibration
    from busride.storage.segments import is_database_url, open_store

    if args.min_passes is not None and args.min_passes < 1:
        raise UserError(f"--min-passes must be ≥ 1, got {args.min_passes}")
    if not is_database_url(args.store) and not Path(args.store).is_file():  # SQLite would create an empty one
        raise UserError(f"{args.store}: no such segment store")
    truth = Path(args.truth)
    for name in ("segments.csv", "passes.csv"):
        if not (truth / name).is_file():
            raise UserError(f"{truth}: no {name} (a ground-truth folder of busride fleet --truth)")
    table = None
    if args.calibration:
        table = load_calibration(args.calibration)  # a CalibrationError (UserError) names the file and what is wrong
    exclude: set[str] = set()
    if args.survey:
        from busride.core.csvinput import read_survey
        exclude = set(read_survey(args.survey))
    with open_store(args.store) as store:
        try:
            text, obj, _ = accuracy.accuracy_outputs(store, truth, table, min_passes=args.min_passes, exclude=exclude)
        except (KeyError, ValueError) as exc:          # a truth CSV without the expected columns / numbers
            raise UserError(f"{truth}: not a ground-truth folder ({type(exc).__name__}: {exc})") from None
    if args.format == "json":
        print(json.dumps(obj, indent=2, allow_nan=True))
    else:
        print(text, end="")
    return 0
