"""CSV files people bring (surveys, pass lists): read with errors that name the file, the line and
the column — never a traceback, never a silently skipped row."""

from __future__ import annotations

import csv
import io
import math

from busride.core.errors import UserError
from busride.core.limits import MAX_IRI_M_PER_KM
from busride.core.output import restore_cell

#: (value, unit, why): the physical limit of a surveyed IRI (busride.core.limits; docs/science.md).
IRI_LIMIT = (MAX_IRI_M_PER_KM, "m/km", "rougher than any road a bus drives; IRI in in/mi?")
#: A profiler survey's relative SE per surveyed segment unless told (class-1 profilers repeat IRI within ≈ 2 %).
DEFAULT_SURVEY_SE = 0.02


def read_csv_rows(path: str, required: list[str]) -> tuple[list[dict[str, str]], list[int]]:
    """The rows of a UTF-8 CSV with at least the ``required`` columns, and each row's line number."""
    from busride.core.textfile import read_utf8
    try:
        text = read_utf8(path)  # not UTF-8: "<path> is not UTF-8 text (byte 0x.. at offset N)"
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a directory, not a CSV file") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read ({exc.strerror})") from None
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        header = reader.fieldnames or []
        missing = [c for c in required if c not in header]
        if missing:
            raise UserError(f"{path}: missing column {missing[0]!r} (has: {', '.join(header) or 'nothing'})")
        rows, lines = [], []
        for row in reader:
            rows.append({k: restore_cell(v) if isinstance(v, str) else v for k, v in row.items()})  # our CSVs' text escape
            lines.append(reader.line_num)
    except csv.Error as exc:  # e.g. a NUL byte: text, but not a CSV
        raise UserError(f"{path} line {reader.line_num}: not a readable CSV ({exc})") from None
    return rows, lines


def checked_number(path: str, line: int, column: str, text: str | None, positive: bool = False,
                   limit: tuple[float, str, str] | None = None) -> float:
    """A finite, non-negative number (``positive``: > 0), at most ``limit`` = (value, unit, why) — a physical
    limit of `busride.core.limits`."""
    try:
        v = float(text) if text is not None and text.strip() else float("nan")
    except ValueError:
        raise UserError(f"{path} line {line}: {column} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise UserError(f"{path} line {line}: {column} is {text!r} (not a finite number)")
    if positive and v <= 0:
        raise UserError(f"{path} line {line}: {column} must be > 0, got {v:g}")
    if v < 0:
        raise UserError(f"{path} line {line}: {column} must not be negative, got {v:g}")
    if limit is not None and v > limit[0]:
        top, unit, why = limit
        raise UserError(f"{path} line {line}: {column} {(text or '').strip()} {unit} is beyond the physical limit of {top:g} {unit} ({why})")
    return v


def read_survey(path: str) -> dict[str, float]:
    """A profiler survey, ``segment_id,iri_m_per_km`` → {segment id: IRI}; each IRI checked (> 0: the
    fits are on logs, and no surveyed road has IRI 0); a segment listed twice is an error."""
    rows, lines = read_csv_rows(path, ["segment_id", "iri_m_per_km"])
    out: dict[str, float] = {}
    for row, line in zip(rows, lines):
        sid = (row["segment_id"] or "").strip()
        if not sid:
            raise UserError(f"{path} line {line}: empty segment_id")
        if sid in out:
            raise UserError(f"{path} line {line}: segment {sid} is listed twice")
        out[sid] = checked_number(path, line, "iri_m_per_km", row["iri_m_per_km"], positive=True, limit=IRI_LIMIT)
    return out
