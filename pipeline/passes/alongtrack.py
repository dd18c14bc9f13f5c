"""Along-track segmentation: cut a GPS track into consecutive 100 m pieces by distance travelled.

Used by ``busride survey`` when no road network is given, and by tests. Same push/flush shape as
``pipeline.matching.FleetMatcher`` so the pipeline stage does not care which one it drives.
Distance is the haversine sum between successive fixes; a fix whose reported speed is below
0.5 m/s adds no distance (GPS jitter at a standstill would otherwise accumulate metres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline.matching.crossings import Crossing
from pipeline.passes.windowing import _haversine
from storage.segments import SegmentRecord

UERE_M = 3.0  # 1-σ horizontal error per unit HDOP (typical consumer GNSS)
STILL_MPS = 0.5


@dataclass
class _Track:
    t: list[float] = field(default_factory=list)
    lat: list[float] = field(default_factory=list)
    lon: list[float] = field(default_factory=list)
    hdop: list[float] = field(default_factory=list)
    dist: list[float] = field(default_factory=list)
    k: int = 0  # index of the segment the bus is in
    t_enter: float = float("nan")
    enter_idx: int = 0


class AlongTrackMatcher:
    def __init__(self, interval_m: float = 100.0, id_format: str = "at:{bus}:{k:05d}") -> None:
        self.interval_m = float(interval_m)
        self.id_format = id_format
        self._tracks: dict[str, _Track] = {}
        self.segments: dict[str, SegmentRecord] = {}

    def _sid(self, bus: str, k: int) -> str:
        return self.id_format.format(bus=bus, k=k)

    def push(self, bus_ids: Any, t_s: Any, lat: Any, lon: Any, speed: Any = None, hdop: Any = None) -> list[Crossing]:
        t = np.atleast_1d(np.asarray(t_s, float))
        buses = np.atleast_1d(np.asarray(bus_ids, dtype=object))
        if buses.size == 1 and t.size > 1:
            buses = np.repeat(buses, t.size)
        lat, lon = np.broadcast_to(np.asarray(lat, float), t.shape), np.broadcast_to(np.asarray(lon, float), t.shape)
        sp = np.full(t.shape, np.nan) if speed is None else np.broadcast_to(np.asarray(speed, float), t.shape)
        hd = np.full(t.shape, np.nan) if hdop is None else np.broadcast_to(np.asarray(hdop, float), t.shape)
        out: list[Crossing] = []
        for bus in sorted(set(buses.tolist())):
            m = buses == bus
            out.extend(self._push_bus(str(bus), t[m], lat[m], lon[m], sp[m], hd[m]))
        return out

    def _push_bus(self, bus: str, t: np.ndarray, lat: np.ndarray, lon: np.ndarray, sp: np.ndarray, hd: np.ndarray) -> list[Crossing]:
        tr = self._tracks.setdefault(bus, _Track())
        order = np.argsort(t, kind="stable")
        t, lat, lon, sp, hd = t[order], lat[order], lon[order], sp[order], hd[order]
        if tr.t:  # drop fixes not after the last one (re-sent / out of order: the matcher is causal)
            keep = t > tr.t[-1]
            t, lat, lon, sp, hd = t[keep], lat[keep], lon[keep], sp[keep], hd[keep]
        if t.size == 0:
            return []
        plat = np.concatenate(([tr.lat[-1]], lat)) if tr.t else lat
        plon = np.concatenate(([tr.lon[-1]], lon)) if tr.t else lon
        step = _haversine(plat[:-1], plon[:-1], plat[1:], plon[1:])
        still = np.isfinite(sp[-step.size:]) & (sp[-step.size:] < STILL_MPS)
        step = np.where(still, 0.0, step)
        d0 = tr.dist[-1] if tr.dist else 0.0
        # cumsum seeded with d0 adds left to right exactly as fix-by-fix pushes would: the same
        # distances (to the last bit) however the fixes are batched
        dist = np.cumsum(np.concatenate(([d0], step))) if not tr.t else np.cumsum(np.concatenate(([d0], step)))[1:]
        if not tr.t:
            tr.t_enter = float(t[0])
        tr.t += t.tolist(); tr.lat += lat.tolist(); tr.lon += lon.tolist(); tr.hdop += hd.tolist(); tr.dist += dist.tolist()
        out = []
        T, D = np.asarray(tr.t), np.asarray(tr.dist)
        while D[-1] >= (tr.k + 1) * self.interval_m:
            boundary = (tr.k + 1) * self.interval_m
            j = int(np.searchsorted(D, boundary))  # first fix at/after the boundary
            j = max(j, 1)
            f = (boundary - D[j - 1]) / max(D[j] - D[j - 1], 1e-9)
            t_exit = float(T[j - 1] + f * (T[j] - T[j - 1]))
            out.append(self._crossing(bus, tr, t_exit, j, f, complete=True))
            tr.k += 1
            tr.t_enter = t_exit
        return out

    def _crossing(self, bus: str, tr: _Track, t_exit: float, j: int, f: float, complete: bool) -> Crossing:
        T = np.asarray(tr.t)
        i0 = int(np.searchsorted(T, tr.t_enter))
        idx = np.arange(i0, j)
        lat_exit = tr.lat[j - 1] + f * (tr.lat[j] - tr.lat[j - 1]) if j < len(tr.t) else tr.lat[-1]
        lon_exit = tr.lon[j - 1] + f * (tr.lon[j] - tr.lon[j - 1]) if j < len(tr.t) else tr.lon[-1]
        coords = [[float(tr.lon[i]), float(tr.lat[i])] for i in idx] + [[float(lon_exit), float(lat_exit)]]
        if i0 > 0 and len(coords) and T[i0] > tr.t_enter:  # start at the interpolated entry point
            g = (tr.t_enter - T[i0 - 1]) / max(T[i0] - T[i0 - 1], 1e-9)
            coords.insert(0, [float(tr.lon[i0 - 1] + g * (tr.lon[i0] - tr.lon[i0 - 1])), float(tr.lat[i0 - 1] + g * (tr.lat[i0] - tr.lat[i0 - 1]))])
        start_m = tr.k * self.interval_m
        end_m = start_m + self.interval_m if complete else float(tr.dist[-1])
        sid = self._sid(bus, tr.k)
        self.segments[sid] = SegmentRecord(sid, road_name=f"along track of {bus}", road_class="track", direction="forward",
                                           chainage_from_m=start_m, chainage_to_m=end_m, length_m=end_m - start_m,
                                           geometry={"type": "LineString", "coordinates": coords})
        dur = max(t_exit - tr.t_enter, 1e-9)
        h = np.asarray(tr.hdop)[idx] if idx.size else np.asarray([np.nan])
        hmed = float(np.nanmedian(h)) if np.isfinite(h).any() else 1.0
        dts = np.diff(T)
        nominal = float(np.median(dts)) if dts.size else 1.0
        speed = (end_m - start_m) / dur
        sig = UERE_M * hmed / max(speed, 0.5)
        return Crossing(bus, sid, float(tr.t_enter), float(t_exit), sig, sig, speed, int(idx.size),
                        float(min(1.0, (idx.size + 1) * nominal / dur)), complete)

    def flush(self, bus_id: str | None = None) -> list[Crossing]:
        """The last, partial piece of each track (complete=False: flagged partial_coverage)."""
        out = []
        for bus in ([bus_id] if bus_id is not None else sorted(self._tracks)):
            tr = self._tracks.get(bus)
            if tr and tr.t and tr.t[-1] > tr.t_enter and tr.dist[-1] > tr.k * self.interval_m:
                out.append(self._crossing(bus, tr, float(tr.t[-1]), len(tr.t), 1.0, complete=False))
                tr.k += 1
                tr.t_enter = tr.t[-1]
        return out
