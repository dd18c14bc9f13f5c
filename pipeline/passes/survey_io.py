"""Readers for one recorded run (``busride survey``): accelerometer CSV and GPS CSV or GPX.

A small reader of its own (the edge's recorded-file source, edge/sources/files.py, was not on
its branch when this was written; the formats follow the same description):
* accel CSV: a header row; a time column (``t``, ``t_s``, ``time``, ``timestamp``: seconds, or ISO
  8601) and 1 or 3 axes (``a``/``acc``/``accel``, or ``x,y,z`` / ``ax,ay,az`` / ``accel_x…``); gravity
  may be included; sampling may be irregular: it is resampled onto a uniform grid at the median rate
  (linear interpolation), and holes longer than 5 median intervals become NaN (a gap: the W_k filter
  resets there rather than bridging them).
* GPS CSV: time, ``lat``/``latitude``, ``lon``/``lng``/``longitude``, optional ``speed``/``speed_mps``
  (m/s) and ``hdop``; or GPX 1.1 ``trkpt`` with ``<time>`` and optional ``<speed>``/``<hdop>``.
"""

from __future__ import annotations

import csv
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from busride.errors import UserError

_TIME = ("t", "t_s", "time", "time_s", "timestamp", "t_ns")


@dataclass
class AccelRun:
    t0_s: float
    rate_hz: float
    samples: np.ndarray  # uniform, vertical, gravity removed by its median (W_k's high-pass does the rest)


@dataclass
class GpsRun:
    t_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    speed_mps: np.ndarray
    hdop: np.ndarray


def _parse_time(text: str, where: str, col: str) -> float:
    try:
        v = float(text)
        return v / 1e9 if col == "t_ns" else v
    except ValueError:
        pass
    try:
        d = datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError:
        raise UserError(f"{where}: time {text!r} is neither seconds nor ISO 8601") from None
    if d.tzinfo is None:
        d = d.replace(tzinfo=timezone.utc)
    return d.timestamp()


def _read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    if not path.exists():
        raise UserError(f"{path}: no such file")
    with path.open(newline="", encoding="utf-8-sig") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    if len(rows) < 2:
        raise UserError(f"{path}: needs a header row and at least one data row")
    return [h.strip().lower() for h in rows[0]], rows[1:]


def _col(header: list[str], names: tuple[str, ...]) -> int | None:
    for n in names:
        if n in header:
            return header.index(n)
    return None


def _numbers(path: Path, rows: list[list[str]], idx: int, name: str) -> np.ndarray:
    out = np.empty(len(rows))
    for i, r in enumerate(rows):
        try:
            out[i] = float(r[idx]) if r[idx].strip() != "" else math.nan
        except (ValueError, IndexError):
            raise UserError(f"{path} line {i + 2}: {name} {r[idx] if idx < len(r) else '(missing)'!r} is not a number") from None
    return out


def read_accel_csv(path: str | Path, vertical_axis: str = "z") -> AccelRun:
    path = Path(path)
    header, rows = _read_csv(path)
    ti = _col(header, _TIME)
    if ti is None:
        raise UserError(f"{path}: no time column (one of {', '.join(_TIME)}) in header {header}")
    ax = vertical_axis.lower()
    ai = _col(header, (ax, f"a{ax}", f"accel_{ax}", f"acc_{ax}", f"a_{ax}"))
    if ai is None:
        ai = _col(header, ("a", "acc", "accel", "acceleration", "a_z"))
    if ai is None:
        others = [i for i in range(len(header)) if i != ti]
        if len(others) == 1:
            ai = others[0]
        else:
            raise UserError(f"{path}: no column for vertical axis {vertical_axis!r} in header {header} (use --vertical-axis)")
    t = np.array([_parse_time(r[ti], f"{path} line {i + 2}", header[ti]) for i, r in enumerate(rows)])
    a = _numbers(path, rows, ai, header[ai])
    ok = np.isfinite(t)
    t, a = t[ok], a[ok]
    order = np.argsort(t, kind="stable")
    t, a = t[order], a[order]
    keep = np.concatenate(([True], np.diff(t) > 0))
    t, a = t[keep], a[keep]
    if t.size < 10:
        raise UserError(f"{path}: only {t.size} samples with distinct times; need at least 10")
    dt_med = float(np.median(np.diff(t)))
    rate = 1.0 / dt_med
    rate = float(round(rate)) if rate > 5 else rate
    grid = t[0] + np.arange(int(math.floor((t[-1] - t[0]) * rate)) + 1) / rate
    finite = np.isfinite(a)
    x = np.interp(grid, t[finite], a[finite])
    # holes: grid points farther than 5 median intervals from any real sample
    j = np.clip(np.searchsorted(t, grid), 1, t.size - 1)
    hole = (t[j] - t[j - 1]) > 5 * dt_med
    x[hole] = np.nan
    med = float(np.nanmedian(x))
    if abs(med) > 3.0:  # gravity included: remove the static part (g, tilt) before weighting
        x = x - med
    return AccelRun(float(grid[0]), rate, x)


def read_gps(path: str | Path) -> GpsRun:
    path = Path(path)
    if path.suffix.lower() == ".gpx":
        return _read_gpx(path)
    header, rows = _read_csv(path)
    ti = _col(header, _TIME)
    la = _col(header, ("lat", "latitude", "lat_deg"))
    lo = _col(header, ("lon", "lng", "longitude", "lon_deg"))
    if ti is None or la is None or lo is None:
        raise UserError(f"{path}: GPS CSV needs time, lat and lon columns; header is {header}")
    t = np.array([_parse_time(r[ti], f"{path} line {i + 2}", header[ti]) for i, r in enumerate(rows)])
    lat, lon = _numbers(path, rows, la, "lat"), _numbers(path, rows, lo, "lon")
    si, hi = _col(header, ("speed", "speed_mps")), _col(header, ("hdop",))
    sp = _numbers(path, rows, si, "speed") if si is not None else np.full(t.size, np.nan)
    hd = _numbers(path, rows, hi, "hdop") if hi is not None else np.full(t.size, np.nan)
    return _check_gps(path, GpsRun(t, lat, lon, sp, hd))


def _read_gpx(path: Path) -> GpsRun:
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise UserError(f"{path}: not a readable GPX file ({exc})") from None
    t, lat, lon, sp, hd = [], [], [], [], []
    for pt in root.iter():
        if not pt.tag.endswith("trkpt"):
            continue
        vals = {c.tag.split("}")[-1]: (c.text or "").strip() for c in pt.iter()}
        if "time" not in vals:
            raise UserError(f"{path}: trkpt at {pt.get('lat')},{pt.get('lon')} has no <time>")
        t.append(_parse_time(vals["time"], str(path), "time"))
        lat.append(float(pt.get("lat")))
        lon.append(float(pt.get("lon")))
        sp.append(float(vals["speed"]) if vals.get("speed") else math.nan)
        hd.append(float(vals["hdop"]) if vals.get("hdop") else math.nan)
    return _check_gps(path, GpsRun(*(np.asarray(v, float) for v in (t, lat, lon, sp, hd))))


def _check_gps(path: Path, g: GpsRun) -> GpsRun:
    if g.t_s.size < 2:
        raise UserError(f"{path}: needs at least 2 GPS fixes, found {g.t_s.size}")
    bad = ~(np.isfinite(g.lat) & np.isfinite(g.lon) & (np.abs(g.lat) <= 90) & (np.abs(g.lon) <= 180))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UserError(f"{path}: fix {i + 1} has an invalid position ({g.lat[i]}, {g.lon[i]})")
    order = np.argsort(g.t_s, kind="stable")
    return GpsRun(*(a[order] for a in (g.t_s, g.lat, g.lon, g.speed_mps, g.hdop)))
