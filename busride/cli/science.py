"""Command line of the science core: ``busride iri``, ``ride``, ``profile generate``, ``calibrate``.

Each command reads files, calls the science functions and renders with ``busride.output``. Every
user mistake becomes one ``UserError`` line (the CLI exits 2); science-core ``ValueError``s are
converted here with the file or option they came from.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from busride.cli.options import ESTIMATOR_CHOICES
from busride.core.csvinput import DEFAULT_SURVEY_SE, checked_number, read_csv_rows, read_survey
from busride.core.errors import UserError
from busride.core.limits import MAX_ABS_ACCEL_M_S2, MAX_RATE_HZ, MAX_SPEED_KMH
from busride.core.output import FORMATS, to_csv, to_json, to_text_table

DEFAULT_SPEEDS = "10,20,30,40,50,60,70,80"
MAX_RUN_IN_S = 60.0  # `ride --run-in`: the quarter-bus transient decays in a few seconds


# --- helpers ------------------------------------------------------------------------------------

def _emit(fmt: str, obj: dict, rows: list[dict], columns: list[str], footer: str = "") -> None:
    if fmt == "json":
        sys.stdout.write(to_json(obj) + "\n")
    elif fmt == "csv":
        sys.stdout.write(to_csv(rows, columns))
    else:
        sys.stdout.write(to_text_table(rows, columns) + footer)


def _read_profile(path: str):
    from busride.pipeline.science.profile_io import ProfileError, read_profile
    try:
        return read_profile(path)
    except ProfileError as exc:
        raise UserError(str(exc)) from None


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise UserError(f"{name} must be a positive number, got {value:g}")
    return value


def _check_length(prof, interval: float, path: str, start: float | None = None) -> None:
    first = prof.start_m if start is None else start
    available = prof.distance_m[-1] - first
    if available + 1e-9 < interval:
        raise UserError(f"{path}: profile from {first:g} m is {available:.3f} m long, shorter than one "
                        f"{interval:g} m interval")


def _speeds(text: str) -> list[float]:
    try:
        values = [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise UserError(f"--speeds: expected comma-separated km/h like 10,20,30, got {text!r}") from None
    if not values:
        raise UserError("--speeds: no speed given")
    for v in values:
        if not (math.isfinite(v) and v > 0):
            raise UserError(f"--speeds: speed must be > 0 km/h, got {v:g}")
        if v > MAX_SPEED_KMH:
            raise UserError(f"--speeds: {v:g} km/h is beyond the physical limit of {MAX_SPEED_KMH:g} km/h (no city bus)")
    if any(b <= a for a, b in zip(values, values[1:])):
        raise UserError(f"--speeds: speeds must increase, got {text!r}")
    return values


def _params(name: str):
    from busride.pipeline.science.quarter_bus import QuarterBusParams
    return QuarterBusParams.from_absolute() if name == "table5" else QuarterBusParams.paper()


# --- busride iri ---------------------------------------------------------------------------------

def _cmd_iri(args: argparse.Namespace) -> int:
    from busride.pipeline.science.iri import iri_intervals
    from busride.pipeline.science.smoothing import round_half_up
    _positive("--interval", args.interval)
    prof = _read_profile(args.profile)
    start_index = 0
    if args.start is not None:
        if not math.isfinite(args.start) or args.start < prof.start_m - 1e-9 or args.start >= prof.distance_m[-1]:
            raise UserError(f"--start {args.start:g} m is outside {args.profile} "
                            f"({prof.start_m:g}–{prof.distance_m[-1]:g} m)")
        start_index = round_half_up((args.start - prof.start_m) / prof.dx_m)
    _check_length(prof, args.interval, args.profile, prof.start_m + start_index * prof.dx_m)
    try:
        res = iri_intervals(prof.elevation_m, prof.dx_m, args.interval, start_index,
                            x0_m=prof.start_m, smoothing=args.smoothing)
    except ValueError as exc:
        raise UserError(f"{args.profile}: {exc}") from None
    rows = [{"start_m": iv.start_m, "end_m": iv.end_m, "iri_m_per_km": iv.iri_m_per_km} for iv in res.intervals]
    obj = {"intervals": rows, "overall_iri_m_per_km": res.overall_iri_m_per_km,
           "dx_m": prof.dx_m, "smoothing": args.smoothing}
    _emit(args.format, obj, rows, ["start_m", "end_m", "iri_m_per_km"],
          f"overall IRI {res.overall_iri_m_per_km:.3f} m/km\n")
    return 0


# --- busride ride --------------------------------------------------------------------------------

def _cmd_ride(args: argparse.Namespace) -> int:
    from busride.pipeline.science.quarter_bus import ride_intervals
    _positive("--speed-kmh", args.speed_kmh)
    if args.speed_kmh > MAX_SPEED_KMH:
        raise UserError(f"--speed-kmh {args.speed_kmh:g} is beyond the physical limit of {MAX_SPEED_KMH:g} km/h (a city bus; ingest refuses faster fixes)")
    _positive("--interval", args.interval)
    if not (100 <= args.fs <= MAX_RATE_HZ):
        raise UserError(f"--fs must be at least 100 Hz (W_k) and at most {MAX_RATE_HZ:g} Hz, got {args.fs:g}")
    if not (math.isfinite(args.run_in) and 0 <= args.run_in <= MAX_RUN_IN_S):
        raise UserError(f"--run-in must be 0..{MAX_RUN_IN_S:g} s (the start-up transient settles in seconds), got {args.run_in:g}")
    prof = _read_profile(args.profile)
    _check_length(prof, args.interval, args.profile)
    try:
        res = ride_intervals(prof.elevation_m, prof.dx_m, args.speed_kmh / 3.6, args.interval,
                             _params(args.params), fs_hz=args.fs, run_in_s=args.run_in, x0_m=prof.start_m)
    except ValueError as exc:
        raise UserError(f"{args.profile}: {exc}") from None
    rows = [{"start_m": r.start_m, "end_m": r.end_m, "bri_m_s2": r.bri_m_s2, "iri_m_per_km": r.iri_m_per_km} for r in res]
    lengths = np.array([r["end_m"] - r["start_m"] for r in rows])
    bri = np.array([r["bri_m_s2"] for r in rows])
    overall = float(np.sqrt(np.sum(bri**2 * lengths) / lengths.sum()))     # RMS over the whole distance
    obj = {"speed_kmh": args.speed_kmh, "params": args.params, "fs_hz": args.fs, "intervals": rows,
           "overall_bri_m_s2": overall}
    columns = ["start_m", "end_m", "bri_m_s2", "iri_m_per_km"]
    if args.estimator is not None:
        _ride_estimates(args, prof, rows)
        obj.update(estimator=args.estimator, noise_m_s2=args.noise_m_s2, seed=args.seed)
        if args.estimator == "ratio":
            obj["calibration"] = args.calibration
        columns += ["iri_estimated_m_per_km", "iri_sigma_m_per_km"]
    _emit(args.format, obj, rows, columns, f"overall BRI {overall:.3f} m/s² at {args.speed_kmh:g} km/h\n")
    return 0


def _ride_estimates(args: argparse.Namespace, prof, rows: list[dict]) -> None:
    """Add the estimator's IRI (and 1 σ) from the simulated, noisy seat signal to every row."""
    from busride.pipeline.science.reconstruction import ride_estimates
    if not (math.isfinite(args.noise_m_s2) and 0 <= args.noise_m_s2 <= MAX_ABS_ACCEL_M_S2):
        raise UserError(f"--noise-m-s2 must be 0..{MAX_ABS_ACCEL_M_S2:g} m/s², got {args.noise_m_s2:g}")
    if args.seed < 0:
        raise UserError(f"--seed must be ≥ 0, got {args.seed}")
    params = _params(args.params)
    table = None
    if args.estimator == "ratio":
        if args.calibration == "model":
            from busride.pipeline.science.calibration_model import derive_model_table
            table = derive_model_table(profiles=30, params=params)   # seed 0: deterministic, ≈ 2 s
        else:
            from busride.pipeline.science.calibration import load_calibration
            table = load_calibration(args.calibration)
    edges = np.array([rows[0]["start_m"]] + [r["end_m"] for r in rows]) - prof.start_m
    try:
        iri, sigma = ride_estimates(prof.elevation_m, prof.dx_m, args.speed_kmh / 3.6, edges, args.estimator,
                                    params=params, fs_hz=args.fs, noise_m_s2=args.noise_m_s2, seed=args.seed,
                                    table=table, run_in_s=args.run_in)
    except ValueError as exc:
        raise UserError(f"{args.profile}: {exc}") from None
    for r, e, u in zip(rows, iri, sigma):
        r["iri_estimated_m_per_km"] = float(e) if np.isfinite(e) else None
        r["iri_sigma_m_per_km"] = float(u) if np.isfinite(u) else None


# --- busride profile generate --------------------------------------------------------------------

def parse_defect(text: str) -> tuple[str, float, dict[str, float]]:
    """``pothole@350:depth=0.05,length=0.6`` → ("pothole", 350.0, {"depth": 0.05, "length": 0.6})."""
    head, _, params = text.partition(":")
    kind, at_sep, at = head.partition("@")
    if not at_sep:
        raise UserError(f"--defect {text!r}: expected KIND@METRES[:key=value,...], e.g. pothole@350:depth=0.05")
    try:
        at_m = float(at)
    except ValueError:
        raise UserError(f"--defect {text!r}: chainage {at!r} is not a number") from None
    size: dict[str, float] = {}
    for item in filter(None, (p.strip() for p in params.split(","))):
        key, eq, val = item.partition("=")
        try:
            if not eq:
                raise ValueError
            size[key.strip()] = float(val)
        except ValueError:
            raise UserError(f"--defect {text!r}: {item!r} is not key=number") from None
    return kind.strip(), at_m, size


def _cmd_generate(args: argparse.Namespace) -> int:
    from busride.pipeline.science import iso8608
    from busride.pipeline.science.profile_io import road_limit_violation, write_profile
    _positive("--length", args.length)
    _positive("--dx", args.dx)
    _positive("--waviness", args.waviness)
    if args.gd_n0 is not None:
        _positive("--gd-n0", args.gd_n0)
    defects = [parse_defect(d) for d in args.defect or []]
    try:
        gd = args.gd_n0 if args.gd_n0 is not None else iso8608.class_gd(args.road_class)
        elev = iso8608.generate_profile(args.length, args.dx, args.road_class, gd_n0=args.gd_n0,
                                        waviness=args.waviness, seed=args.seed)
        for kind, at_m, size in defects:
            elev = iso8608.add_defect(elev, args.dx, kind, at_m, **size)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    bad_road = road_limit_violation(elev, args.dx)
    if bad_road is not None:  # never write a profile `busride iri` would refuse
        raise UserError(f"--out {args.out}: not written, the generated profile is no road: {bad_road[1]}; "
                        f"choose a smoother --class, a lower --waviness, a shorter --length or smaller defects")
    comment = (f"ISO 8608 profile: class {iso8608.class_of_gd(gd)}, G_d(n0)={gd:.6g} m^3, waviness {args.waviness:g}, "
               f"seed {args.seed}, dx {args.dx:g} m\n" + "".join(f"defect {d}\n" for d in args.defect or []))
    try:
        write_profile(args.out, elev, args.dx, comment=comment.rstrip())
    except OSError as exc:
        raise UserError(f"--out {args.out}: cannot write ({exc.strerror})") from None
    print(f"wrote {args.out}: {elev.size} samples, {(elev.size - 1) * args.dx:g} m, class {iso8608.class_of_gd(gd)} "
          f"(G_d(n0) = {gd * 1e6:.4g}e-6 m³), {len(defects)} defect(s)", file=sys.stderr)
    return 0


# --- busride calibrate ---------------------------------------------------------------------------

def _table_output(args: argparse.Namespace, tables: list, fits: list | None = None) -> int:
    def flat(t, fit=None) -> dict[str, Any]:
        d: dict[str, Any] = {"speeds_kmh": list(t.speeds_kmh), "b1": list(t.b1), "r2": list(t.r2),
                             "n_points": list(t.n_points or []), "sigma_rel": list(t.sigma_rel or [])}
        if fit is not None:  # field calibration: the fit's uncertainty and where each node sits
            ok = fit.fitted
            d.update({"bins_kmh": [b.centre_kmh for b in ok], "n_segments": list(t.n_segments or []),
                      "b1_se_rel": list(t.b1_se_rel or []),
                      "b1_ci_low": [_exp(b.ci_low) for b in ok], "b1_ci_high": [_exp(b.ci_high) for b in ok],
                      "b1_se_rel_bootstrap": [_finite_or_none(b.se_bootstrap) for b in ok],
                      "refused_bins_kmh": [b.centre_kmh for b in fit.refused]})
        d.update({"bus_type": t.bus_type, "source": t.source, "notes": t.notes})
        return d

    from busride.pipeline.science.calibration import check_usable
    for t in tables:  # every table before any is written: never a file the pipeline would refuse (or misuse)
        try:
            check_usable(t, f"bus type {t.bus_type!r}" if t.bus_type else "the fitted table")
        except ValueError as exc:
            raise UserError(f"{exc}; no table written (look at that bin's passes and surveyed IRIs)") from None
    if args.out:
        for t in tables:
            out = args.out if len(tables) == 1 else _per_type_path(args.out, t.bus_type)
            try:
                t.save(out)
            except OSError as exc:
                raise UserError(f"--out {out}: cannot write ({exc.strerror})") from None
            print(f"wrote {out}", file=sys.stderr)
    fits_or_none = fits if fits is not None else [None] * len(tables)
    if fits is not None and getattr(args, "report", None):
        _write_report(args.report, list(zip(tables, fits)))
    if fits is None:
        columns = ["bus_type", "speed_kmh", "b1", "r2", "n_points"]
        rows = [{"bus_type": t.bus_type, "speed_kmh": v, "b1": t.b1[i], "r2": t.r2[i],
                 "n_points": (t.n_points or [None] * len(t.b1))[i]} for t in tables for i, v in enumerate(t.speeds_kmh)]
    else:
        columns = ["bus_type", "bin_kmh", "speed_kmh", "b1", "ci_low", "ci_high", "b1_se_rel", "n_segments", "n_points", "r2"]
        rows = [{"bus_type": t.bus_type, "bin_kmh": b.centre_kmh, "speed_kmh": round(b.mean_speed_kmh, 2),
                 "b1": round(t.b1[i], 5), "ci_low": round(_exp(b.ci_low), 5), "ci_high": round(_exp(b.ci_high), 5),
                 "b1_se_rel": round(b.se, 4), "n_segments": b.n_segments, "n_points": b.n_passes, "r2": round(t.r2[i], 3)}
                for t, f in zip(tables, fits) for i, b in enumerate(f.fitted)]
    obj = flat(tables[0], fits_or_none[0]) if len(tables) == 1 else {"tables": [flat(t, f) for t, f in zip(tables, fits_or_none)]}
    _emit(args.format, obj, rows, columns)
    return 0


def _exp(x: float) -> float:
    return math.inf if x > 709.0 else math.exp(x)


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _report_kind(path: str) -> str | None:
    suffix = Path(path).suffix.lower()
    return "html" if suffix in (".html", ".htm") else "md" if suffix == ".md" else None


def _write_report(path: str, parts: list) -> None:
    """--report FILE: .html (self-contained, the plots inline) or .md (plots as FILE[.type].svg beside it)."""
    from busride.pipeline.science.calibration_report import report_html, report_markdown, residual_svg
    p = Path(path)
    kind = _report_kind(path)
    files: list[tuple[Path, str]] = []
    if kind == "html":
        files.append((p, report_html(parts)))
    elif kind == "md":
        md_parts = []
        for t, fit in parts:
            svg = p.with_suffix(".svg") if len(parts) == 1 else Path(_per_type_path(str(p.with_suffix(".svg")), t.bus_type))
            files.append((svg, residual_svg(fit, f"log residuals, bus type {t.bus_type}")))
            md_parts.append((t, fit, svg.name))
        files.append((p, report_markdown(md_parts)))
    else:
        raise UserError(f"--report {path}: give a .html file (plots inline) or a .md file (plots as .svg beside it)")
    for f, text in files:
        try:
            f.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise UserError(f"--report {f}: cannot write ({exc.strerror})") from None
        print(f"wrote {f}", file=sys.stderr)


def _per_type_path(out: str, bus_type: str) -> str:
    p = Path(out)
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in bus_type) or "unknown"
    return str(p.with_name(f"{p.stem}.{safe}{p.suffix or '.json'}"))


def _cmd_calibrate_fleet(args: argparse.Namespace) -> int:
    """``busride calibrate fleet --store DB``: per-bus gains, drift alarms, the per-bus table, the map
    recomputed (`busride.pipeline.passes.fleet.calibrate_fleet`, docs/calibration.md)."""
    import json

    from busride.cli.passes import _open_store
    from busride.pipeline.passes.aggregate import Summarizer
    from busride.pipeline.passes.exports import buses_rows, segment_counts
    from busride.pipeline.passes.fleet import calibrate_fleet
    from busride.pipeline.science.calibration import load_calibration

    if not args.store:
        raise UserError("calibrate fleet needs --store DB (the segment store whose passes are cross-calibrated)")
    if args.passes or args.report:
        raise UserError("calibrate fleet takes --store [--survey], not --passes/--report (that is the field calibration)")
    if args.bootstrap < 0 or args.min_shared < 1:
        raise UserError("--bootstrap must be ≥ 0 and --min-shared ≥ 1")
    if not (math.isfinite(args.survey_se) and 0 <= args.survey_se < 1):
        raise UserError(f"--survey-se is a relative SE, 0 ≤ F < 1, got {args.survey_se}")
    tables = {}
    for path in args.calibration or ():
        t = load_calibration(path)
        tables[t.bus_type or "default"] = t
    anchors = tuple(b for b in (args.anchor or "").split(",") if b)
    survey = read_survey(args.survey) if args.survey else None
    with _open_store(args.store) as st:
        stored = st.passes() if anchors or survey is not None else []   # one read for both checks
        missing = [b for b in anchors if b not in {p.bus_id for p in stored}]
        if missing:
            raise UserError(f"--anchor: no passes of {', '.join(missing)} in {args.store}")
        summ = Summarizer(segment_counts(st)["min_passes"], calibration=tables or None)
        if survey is not None:
            driven = {p.segment_id for p in stored if not p.flags}   # usable: no flag (the fit's passes)
            if not driven & set(survey):
                raise UserError(f"--survey {args.survey}: none of its {len(survey)} segments has a usable pass in "
                                f"{args.store} (segment ids as in `busride export segments`)")
        report = calibrate_fleet(st, summ, anchor_buses=anchors, min_shared=args.min_shared, bootstrap=args.bootstrap,
                                 seed=args.seed, reference=survey, reference_rel_se=args.survey_se)
        rows = buses_rows(st)
    from busride.cli.passes import buses_text
    if args.format == "json":
        body = json.loads(buses_text(rows, "json"))
        print(to_json({**body, "drift_alarms": report.alarms, "sigma_log_iri": report.sigma,
                       "segments_recomputed": report.segments_recomputed, "anchored_by": report.anchored_by}))
    elif args.format == "csv":
        sys.stdout.write(buses_text(rows, "csv"))
    else:
        sys.stdout.write(to_text_table(rows, floatfmt="{:.4f}"))
        print(f"{len(rows)} buses; drift alarms: {', '.join(report.alarms) or 'none'}; per-pass σ(log IRI) "
              f"{report.sigma:.3f}; {report.segments_recomputed} segments recomputed with the gains")
        by_survey = sorted(b for b, how in report.anchored_by.items() if how == "reference")
        if survey is not None:
            print(f"anchored to the survey's segments: {', '.join(by_survey) or 'no bus (no group drives a surveyed segment)'}")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    if getattr(args, "what", None) == "fleet":
        return _cmd_calibrate_fleet(args)
    if getattr(args, "store", None) or getattr(args, "anchor", None):
        raise UserError("--store/--anchor are for `busride calibrate fleet`")
    if (args.survey is None) != (args.passes is None):
        raise UserError("field calibration needs both --survey and --passes")
    if args.survey is not None:
        if args.seat_ahead_m or args.wheelbase_m:
            raise UserError("--seat-ahead-m / --wheelbase-m are for a model calibration: a field calibration measures "
                            "the buses as they are")
        tables, fits = _field_calibration(args)
        return _table_output(args, tables, fits)
    if args.report:
        raise UserError("--report is for a field calibration (--survey and --passes)")
    return _table_output(args, [_model_calibration(args)])


def _model_calibration(args: argparse.Namespace):
    from tqdm import tqdm

    from busride.pipeline.science.calibration_model import derive_model_table

    if args.profiles < 1:
        raise UserError(f"--profiles must be ≥ 1, got {args.profiles}")
    _positive("--length", args.length)
    _positive("--interval", args.interval)
    _positive("--dx", args.dx)
    _positive("--waviness", args.waviness)
    if args.length + 1e-9 < args.interval:
        raise UserError(f"--length {args.length:g} m is shorter than one {args.interval:g} m interval")
    speeds = _speeds(args.speeds)
    from busride.pipeline.science import iso8608
    try:
        iso8608.gd_range(args.class_range)
    except ValueError as exc:
        raise UserError(f"--class-range: {exc}") from None
    params = _params(args.params)
    from busride.pipeline.science.calibration_model import check_seat
    try:
        check_seat(args.seat_ahead_m, args.wheelbase_m)
    except ValueError as exc:
        raise UserError(f"--seat-ahead-m / --wheelbase-m: {exc}") from None
    wav_range = None
    if args.waviness_range is not None:
        try:
            wav_range = tuple(float(w) for w in args.waviness_range.split("-"))
        except ValueError:
            wav_range = ()
        if len(wav_range) != 2 or not all(math.isfinite(w) and w > 0 for w in wav_range) or wav_range[0] > wav_range[1]:
            raise UserError(f"--waviness-range must be LO-HI with 0 < LO ≤ HI (e.g. 1.8-3.0), got {args.waviness_range!r}")
    with tqdm(total=args.profiles * len(speeds), desc="calibrate", unit="run", file=sys.stderr, disable=None) as bar:
        try:
            return derive_model_table(profiles=args.profiles, length_m=args.length, class_range=args.class_range,
                                      waviness=args.waviness, speeds_kmh=speeds, seed=args.seed, dx_m=args.dx,
                                      interval_m=args.interval, fs_hz=args.fs, params=params, progress=bar.update,
                                      seat_ahead_m=args.seat_ahead_m, wheelbase_m=args.wheelbase_m,
                                      waviness_range=wav_range)
        except ValueError as exc:
            raise UserError(str(exc)) from None


def _bin_width(speeds: list[float]) -> float:
    return float(min(np.diff(speeds))) if len(speeds) > 1 else 10.0


# The physical limits of the field-calibration inputs (busride.core.limits; docs/science.md).
_SPEED_LIMIT = (MAX_SPEED_KMH, "km/h", "no city bus; ingest refuses faster fixes")
_BRI_LIMIT = (MAX_ABS_ACCEL_M_S2, "m/s²", "an RMS cannot exceed the largest acceleration ingest accepts")


def _field_calibration(args: argparse.Namespace) -> tuple[list, list]:
    from busride.pipeline.science.calibration_fit import fit_ratio_table
    speeds = _speeds(args.speeds)
    if args.min_segments < 2:
        raise UserError(f"--min-segments must be ≥ 2 (a standard error needs two segments), got {args.min_segments}")
    if args.bootstrap < 0:
        raise UserError(f"--bootstrap must be ≥ 0, got {args.bootstrap}")
    if args.report and _report_kind(args.report) is None:  # before any work or any file written
        raise UserError(f"--report {args.report}: give a .html file (plots inline) or a .md file (plots as .svg beside it)")
    iri_of = read_survey(args.survey)
    passes, plines = read_csv_rows(args.passes, ["segment_id", "bus_type", "speed_kmh", "bri_m_s2", "flags"])
    by_type: dict[str, list[tuple[float, float, float, str]]] = {}
    for row, line in zip(passes, plines):
        if (row.get("flags") or "").strip():
            continue                                     # flagged passes are not calibration-grade
        bus_type = (row["bus_type"] or "").strip()
        if args.bus_type is not None and bus_type != args.bus_type:
            continue
        seg = (row["segment_id"] or "").strip()
        if seg not in iri_of:
            continue                                     # segment not surveyed
        v = checked_number(args.passes, line, "speed_kmh", row["speed_kmh"], positive=True, limit=_SPEED_LIMIT)
        bri = checked_number(args.passes, line, "bri_m_s2", row["bri_m_s2"], positive=True, limit=_BRI_LIMIT)
        by_type.setdefault(bus_type, []).append((bri, iri_of[seg], v, seg))
    if not by_type:
        what = f" of bus type {args.bus_type!r}" if args.bus_type is not None else ""
        raise UserError(f"{args.passes}: no unflagged pass{what} on a segment of {args.survey}")
    tables, fits = [], []
    for bus_type in sorted(by_type):
        rows = by_type[bus_type]
        a = np.array([r[:3] for r in rows], dtype=float)
        segs = np.array([r[3] for r in rows], dtype=object)
        try:
            table, fit = fit_ratio_table(a[:, 0], a[:, 1], a[:, 2], segs, speeds, bin_width_kmh=_bin_width(speeds),
                                         min_segments=args.min_segments, min_passes=args.min_points,
                                         n_bootstrap=args.bootstrap, seed=args.seed,
                                         source=f"busride calibrate (field): {args.passes} against survey {args.survey}",
                                         bus_type=bus_type)
        except ValueError as exc:
            raise UserError(f"bus type {bus_type!r}: {exc}; survey more segments at those speeds or lower --min-segments") from None
        for b in fit.refused:  # left out of the table: say so, naming the bin
            print(f"calibrate: bus type {bus_type!r}: {b.describe_refusal(args.min_segments, args.min_points)}: "
                  f"bin left out of the table", file=sys.stderr)
        tables.append(table)
        fits.append(fit)
    return tables, fits


# --- registration --------------------------------------------------------------------------------

def _format_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--format", choices=FORMATS, default="text", help="output format (default: text table)")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("iri", help="International Roughness Index of a profile (ASTM E1926)",
                              description="IRI (m/km) per interval and overall of a longitudinal profile with the ASTM E1926 "
                                          "golden car (250 mm moving average, 11 m initialisation, exact state transition).\n"
                                          "PROFILE: text/CSV rows 'distance_m elevation_m' (comma or whitespace separated, "
                                          "optional header, '#' comments), uniformly spaced.")
    p.add_argument("profile", metavar="PROFILE", help="profile file (distance_m, elevation_m)")
    p.add_argument("--interval", type=float, default=100.0, metavar="M", help="interval length in m (default: 100)")
    p.add_argument("--start", type=float, default=None, metavar="M",
                   help="chainage (m, the file's distance) where the first interval starts, rounded to the nearest station (default: the first station); "
                        "the car still runs from the first station")
    p.add_argument("--smoothing", choices=("exact", "astm"), default="exact",
                   help="250 mm moving average: 'exact' = exactly 250 mm for any spacing (default); 'astm' = the "
                        "standard's whole-sample window, rounded half up")
    _format_arg(p)
    p.set_defaults(func=_cmd_iri)

    p = subparsers.add_parser("ride", help="simulate the quarter-bus on a profile: BRI and IRI per interval",
                              description="Drive the paper's 3-DOF quarter-bus over PROFILE at a constant speed; report the "
                                          "Bus Ride Index (W_k-weighted RMS seat acceleration, m/s²) and golden-car IRI per interval.")
    p.add_argument("profile", metavar="PROFILE", help="profile file (distance_m, elevation_m)")
    p.add_argument("--speed-kmh", type=float, required=True, metavar="V", help="bus speed in km/h (> 0)")
    p.add_argument("--interval", type=float, default=100.0, metavar="M", help="interval length in m (default: 100)")
    p.add_argument("--params", choices=("paper", "table5"), default="paper",
                   help="quarter-bus parameters: 'paper' = normalised Table 6 (m_p 0.0125, default); 'table5' = "
                        "absolute Table 5 / M_s 5628 kg")
    p.add_argument("--fs", type=float, default=400.0, metavar="HZ", help="simulation / W_k sampling rate in Hz (≥ 100, default: 400)")
    p.add_argument("--run-in", type=float, default=4.0, metavar="S",
                   help="seconds of mirrored run-in before the first station to settle the start-up transient "
                        "(default: 4; 0 = start at rest)")
    p.add_argument("--estimator", choices=ESTIMATOR_CHOICES,
                   help="also estimate each interval's IRI from the simulated seat signal (with sensor noise): "
                        "'reconstruction' = deconvolved profile + golden car; 'ratio' = BRI / b1(v) of --calibration. "
                        "Adds iri_estimated_m_per_km and iri_sigma_m_per_km (1 σ)")
    p.add_argument("--noise-m-s2", type=float, default=0.02, metavar="SIGMA",
                   help="with --estimator: white sensor noise RMS in m/s² added to the seat signal (default: 0.02)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="with --estimator: noise seed (default: 0)")
    p.add_argument("--calibration", default="model", metavar="FILE",
                   help="with --estimator ratio: a table JSON, 'paper' (Table 8), or 'model' (default: derived from "
                        "30 generated w = 2 profiles with --params, seed 0)")
    _format_arg(p)
    p.set_defaults(func=_cmd_ride)

    prof = subparsers.add_parser("profile", help="road profile tools (generate)")
    psub = prof.add_subparsers(dest="profile_command", metavar="SUBCOMMAND")
    prof.set_defaults(func=lambda a: (prof.print_help(), 2)[1])
    p = psub.add_parser("generate", help="generate an ISO 8608 random road profile",
                        description="Write an artificial ISO 8608 profile (G_d(n) = G_d(n0)·(n/0.1)^-w, random phases, "
                                    "harmonics up to Nyquist) with optional local defects, in the format `busride iri` reads.\n"
                                    "Defects: KIND@METRES[:key=value,...]; pothole (depth, length), bump (height, length), "
                                    "patch_edge (height, ramp); sizes in m, e.g. pothole@350:depth=0.05,length=0.6")
    p.add_argument("--class", dest="road_class", default="B", metavar="CLASS", help="ISO 8608 class A–H (default: B; its geometric-mean G_d(n0))")
    p.add_argument("--gd-n0", type=float, default=None, metavar="M3",
                   help="G_d(n0) in m³ at n0 = 0.1 cycle/m, e.g. 64e-6 (overrides --class)")
    p.add_argument("--length", type=float, default=1000.0, metavar="M", help="profile length in m (default: 1000)")
    p.add_argument("--dx", type=float, default=0.025, metavar="M", help="sample spacing in m (default: 0.025)")
    p.add_argument("--seed", type=int, default=1, metavar="N", help="random seed (default: 1)")
    p.add_argument("--waviness", type=float, default=2.0, metavar="W", help="PSD exponent w (default: 2)")
    p.add_argument("--defect", action="append", metavar="SPEC", help="add a defect (repeatable), e.g. bump@120:height=0.08,length=3")
    p.add_argument("--out", required=True, metavar="FILE", help="output profile CSV")
    p.set_defaults(func=_cmd_generate)

    p = subparsers.add_parser("calibrate", help="derive a BRI→IRI table b1(v) (simulation or field)",
                              description="Model calibration (default): simulate the quarter-bus over a population of ISO 8608 "
                                          "profiles (G_d(n0) log-uniform across --class-range), compute BRI and golden-car IRI per "
                                          "interval and fit BRI = b1·IRI through the origin per speed.\n"
                                          "Field calibration (--survey and --passes): fit b1 per speed bin and bus type from "
                                          "unflagged passes against surveyed IRI: a fit of log(BRI/IRI) with surveyed segments as the unit, each bin at "
                                          "its segments' mean speed, with segment-clustered and bootstrap standard errors. Writes a JSON calibration table (--out) the "
                                          "pipeline loads.")
    p.add_argument("what", nargs="?", choices=("fleet",), default=None,
                   help="fleet: cross-calibrate the buses of a segment store against each other (--store): per-bus "
                        "gain with a 95%% CI, drift alarms, health; writes the store's per-bus table and recomputes the map")
    p.add_argument("--profiles", type=int, default=100, metavar="N", help="number of generated profiles (default: 100)")
    p.add_argument("--length", type=float, default=300.0, metavar="M", help="length of each profile in m (default: 300)")
    p.add_argument("--interval", type=float, default=100.0, metavar="M", help="interval length in m (default: 100)")
    p.add_argument("--class-range", default="A-C", metavar="RANGE", help="ISO 8608 class range, e.g. A-C or B (default: A-C)")
    p.add_argument("--waviness", type=float, default=2.0, metavar="W", help="PSD exponent w (default: 2)")
    p.add_argument("--dx", type=float, default=0.025, metavar="M", help="profile spacing in m (default: 0.025, as the paper's field profiles)")
    p.add_argument("--speeds", default=DEFAULT_SPEEDS, metavar="LIST", help=f"speed bins in km/h (default: {DEFAULT_SPEEDS})")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed: model profiles, field bootstrap (default: 0)")
    p.add_argument("--params", choices=("paper", "table5"), default="paper", help="quarter-bus parameter set (see `busride ride`)")
    p.add_argument("--fs", type=float, default=400.0, metavar="HZ", help="simulation rate in Hz (default: 400)")
    p.add_argument("--waviness-range", default=None, metavar="LO-HI",
                   help="model calibration: each profile's waviness uniform in LO-HI (e.g. 1.8-3.0: the roads' stated "
                        "range) instead of --waviness")
    p.add_argument("--seat-ahead-m", type=float, default=0.0, metavar="M",
                   help="model calibration: the seat sensor's distance ahead of the rear axle, as [pipeline] seat_ahead_m "
                        "(default: 0, over it; docs/calibration.md)")
    p.add_argument("--wheelbase-m", type=float, default=0.0, metavar="M",
                   help="model calibration: the bus type's wheelbase, as [pipeline] wheelbase_m (needed with --seat-ahead-m)")
    p.add_argument("--survey", metavar="SURVEY.csv", help="field calibration: surveyed IRI, columns segment_id,iri_m_per_km; "
                                                         "calibrate fleet: anchor each group of buses to the surveyed "
                                                         "segments it drives (instead of its median bus)")
    p.add_argument("--survey-se", type=float, default=DEFAULT_SURVEY_SE, metavar="F",
                   help=f"calibrate fleet: the survey's relative SE per segment (default: {DEFAULT_SURVEY_SE:g}, a class-1 profiler)")
    p.add_argument("--passes", metavar="PASSES.csv",
                   help="field calibration: the pipeline's passes CSV (segment_id,bus_type,speed_kmh,bri_m_s2,flags); "
                        "only passes with empty flags are used")
    p.add_argument("--bus-type", default=None, metavar="TYPE", help="field calibration: only this bus type (default: one table per type)")
    p.add_argument("--min-segments", type=int, default=5, metavar="N",
                   help="field calibration: fewest surveyed segments for a speed bin (≥ 2, default: 5); sparser bins are left out and named")
    p.add_argument("--min-points", type=int, default=3, metavar="N", help="field calibration: also fewest passes for a speed bin (default: 3)")
    p.add_argument("--bootstrap", type=int, default=2000, metavar="N",
                   help="field calibration: segment-bootstrap resamples, seeded by --seed (default: 2000; 0: none)")
    p.add_argument("--report", metavar="FILE",
                   help="field calibration: write a report (per bin b1, 95%% CIs, segments, passes, mean speed, residual plot): "
                        "FILE.html (plots inline) or FILE.md (plots as SVG beside it)")
    p.add_argument("--out", metavar="FILE", help="write the calibration table JSON here (several bus types: FILE.<type>.json)")
    p.add_argument("--store", metavar="DB", help="calibrate fleet: the segment store (SQLite file or postgresql:// URL)")
    p.add_argument("--anchor", metavar="BUS,…", help="calibrate fleet: anchor the gains to these buses' mean (e.g. "
                                                    "field-calibrated ones; default: the fleet's median bus = 1)")
    p.add_argument("--min-shared", type=int, default=10, metavar="N",
                   help="calibrate fleet: fewest segments shared with other buses before a bus's gain is applied (default: 10)")
    p.add_argument("--calibration", action="append", metavar="FILE",
                   help="calibrate fleet: the calibration table(s) whose b1 SE the recomputed intervals carry (repeatable)")
    _format_arg(p)
    p.set_defaults(func=_cmd_calibrate)
