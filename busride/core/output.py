"""Rendering command results as text, JSON or CSV: one place, so every command formats alike.

CSV (docs/exports.md, "CSV dialect"): RFC 4180 (`,` between fields, `"` quoting where needed,
UTF-8), one header row, LF line ends; list values joined with `;` inside their cell; NaN/None as an
empty cell. Text cells are neutralised against spreadsheet formula injection (`neutralise_cell`);
numbers are written as numbers, whatever their sign.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from typing import Any, Iterable, Mapping

FORMATS = ("text", "json", "csv")


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON data: NaN/inf → null (JSON has neither; better null than invalid JSON),
    numpy scalars → Python numbers, tuples → lists. The one such rule for every JSON busride writes
    (stdout, the store's properties, the map page and its HTTP API)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalar
        return json_safe(value.item())
    return value


def to_json(obj: Any) -> str:
    return json.dumps(json_safe(obj), indent=2, allow_nan=False)


# A spreadsheet (Excel, LibreOffice Calc, Google Sheets) evaluates a cell whose text starts with one
# of these as a formula: `=HYPERLINK(...)` from a road name or a bus id would run in a planner's
# spreadsheet. OWASP's recommendation: prefix such a cell with `'`, which the spreadsheet reads as
# "this is text". The same rule applies after a `;` inside a cell, because a spreadsheet set to `;`
# as its list separator splits our comma-separated cell there. Leading `'`s before a trigger are
# counted in the pattern so that `restore_cell` undoes exactly one prefix: the rule is invertible.
FORMULA_TRIGGERS = "=+-@\t\r"
_HAZARD = re.compile(r"(^|;)('*[=+\-@\t\r])")
_NEUTRALISED = re.compile(r"(^|;)'('*[=+\-@\t\r])")


def neutralise_cell(text: str) -> str:
    """A text cell as written to CSV: ``'`` before a formula trigger at its start or after a ``;``."""
    return _HAZARD.sub(r"\1'\2", text)


def restore_cell(text: str) -> str:
    """The original text of a cell `neutralise_cell` wrote (for readers of our own CSVs)."""
    return _NEUTRALISED.sub(r"\1\2", text)


def _csv_cell(value: Any) -> Any:
    """Numbers stay numbers (``-0.5`` is a number, not a formula); text is neutralised."""
    if isinstance(value, (list, tuple)):
        value = ";".join(map(str, value))
    if isinstance(value, str):
        return neutralise_cell(value)
    return value


def to_csv(rows: Iterable[Mapping[str, Any]], columns: list[str] | None = None) -> str:
    rows = list(rows)
    if columns is None:
        columns = list(rows[0].keys()) if rows else []
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _csv_cell(v) for k, v in json_safe(dict(row)).items()})
    return buf.getvalue()


def to_text_table(rows: Iterable[Mapping[str, Any]], columns: list[str] | None = None, floatfmt: str = "{:.3f}") -> str:
    rows = list(rows)
    if columns is None:
        columns = list(rows[0].keys()) if rows else []

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "-" if not math.isfinite(v) else floatfmt.format(v)
        if isinstance(v, (list, tuple)):  # the same list separator as in a CSV cell
            return ";".join(map(str, v)) or "-"
        return "-" if v is None else str(v)

    cells = [[fmt(r.get(c)) for c in columns] for r in rows]
    widths = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.rjust(w) for c, w in zip(columns, widths))]
    lines += ["  ".join(v.rjust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join(lines) + "\n"
