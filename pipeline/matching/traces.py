"""Reading GPS traces for ``busride match``: GPX 1.1 track points or CSV.

CSV columns (header required, case-insensitive): ``t_s`` (seconds) or ``time`` (ISO 8601 or
seconds), ``lat``, ``lon`` (or ``lng``/``longitude``/``latitude``), optional ``speed`` (m/s),
``hdop``, ``bus_id``. GPX: ``trkpt`` lat/lon + ``time``; ``speed`` / ``hdop`` children if present.
"""

from __future__ import annotations

import csv
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np


@dataclass
class TraceData:
    bus_id: list[str]
    t_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    speed: np.ndarray | None
    hdop: np.ndarray | None


def _time(v: str, where: str) -> float:
    v = v.strip()
    try:
        return float(v)
    except ValueError:
        pass
    try:
        return datetime.fromisoformat(v.replace("Z", "+00:00")).timestamp()
    except ValueError:
        raise ValueError(f"{where}: bad time {v!r} (ISO 8601 or seconds)") from None


def read_trace(path: str | Path) -> TraceData:
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: no such file")
    text = p.read_text("utf-8-sig")
    if p.suffix.lower() == ".gpx" or text.lstrip().startswith("<"):
        return _gpx(text, str(p))
    return _csv(text, str(p))


def _gpx(text: str, where: str) -> TraceData:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ValueError(f"{where}: not valid GPX/XML ({exc})") from None
    t, la, lo, sp, hd = [], [], [], [], []
    name = Path(where).stem
    for i, pt in enumerate(el for el in root.iter() if el.tag.split("}")[-1] == "trkpt"):
        kids = {c.tag.split("}")[-1]: (c.text or "") for c in pt.iter()}
        if "time" not in kids:
            raise ValueError(f"{where}: trkpt {i}: no <time>")
        try:
            la.append(float(pt.attrib["lat"]))
            lo.append(float(pt.attrib["lon"]))
        except (KeyError, ValueError):
            raise ValueError(f"{where}: trkpt {i}: bad lat/lon") from None
        t.append(_time(kids["time"], f"{where}: trkpt {i}"))
        sp.append(float(kids["speed"]) if kids.get("speed") else math.nan)
        hd.append(float(kids["hdop"]) if kids.get("hdop") else math.nan)
    if not t:
        raise ValueError(f"{where}: no track points")
    sp_a, hd_a = np.array(sp), np.array(hd)
    return TraceData([name] * len(t), np.array(t), np.array(la), np.array(lo),
                     sp_a if np.isfinite(sp_a).any() else None, hd_a if np.isfinite(hd_a).any() else None)


def _csv(text: str, where: str) -> TraceData:
    rows = list(csv.DictReader(text.splitlines()))
    if not rows:
        raise ValueError(f"{where}: no rows (a header line and one row per fix expected)")
    cols = {c.lower().strip(): c for c in rows[0].keys() if c}
    pick = lambda *names: next((cols[n] for n in names if n in cols), None)
    ct, cla, clo = pick("t_s", "time", "timestamp", "t"), pick("lat", "latitude"), pick("lon", "lng", "longitude")
    missing = [n for n, c in (("t_s/time", ct), ("lat", cla), ("lon", clo)) if c is None]
    if missing:
        raise ValueError(f"{where}: missing column(s) {', '.join(missing)} (have {', '.join(cols)})")
    csp, chd, cb = pick("speed", "speed_mps"), pick("hdop"), pick("bus_id", "bus")
    t, la, lo, sp, hd, bus = [], [], [], [], [], []
    name = Path(where).stem
    for i, r in enumerate(rows):
        line = i + 2
        try:
            la.append(float(r[cla]))
            lo.append(float(r[clo]))
        except (TypeError, ValueError):
            raise ValueError(f"{where} line {line}: bad lat/lon {r[cla]!r}, {r[clo]!r}") from None
        if not (-90 <= la[-1] <= 90 and -180 <= lo[-1] <= 180):
            raise ValueError(f"{where} line {line}: lat/lon out of range ({la[-1]}, {lo[-1]})")
        t.append(_time(r[ct] or "", f"{where} line {line}"))
        sp.append(float(r[csp]) if csp and r.get(csp) not in (None, "") else math.nan)
        hd.append(float(r[chd]) if chd and r.get(chd) not in (None, "") else math.nan)
        bus.append(r[cb] if cb else name)
    sp_a, hd_a = np.array(sp), np.array(hd)
    return TraceData(bus, np.array(t), np.array(la), np.array(lo),
                     sp_a if np.isfinite(sp_a).any() else None, hd_a if np.isfinite(hd_a).any() else None)
