"""One recording, offline: the same stages as the live pipeline (windowing, matching, passes).

With a network, the network's matcher cuts the run into its segments; without, the track is cut
into consecutive 100 m pieces by distance travelled (`AlongTrackMatcher`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from pipeline.passes.alongtrack import AlongTrackMatcher
from pipeline.passes.pass_ import Pass
from pipeline.passes.stage import PipelineStage
from pipeline.passes.survey_io import AccelRun, GpsRun

SURVEY_COLUMNS = ["start_m", "end_m", "segment_id", "t_enter", "t_exit", "speed_kmh", "bri_m_s2", "iri_m_per_km", "flags"]
BLOCK_S = 1.0  # feed the recording in 1 s blocks, as a bus would send it


def run_survey(accel: AccelRun, gps: GpsRun, network: Any = None, bus_type: str = "default",
               calibration: Any = None, bus_id: str = "survey", interval_m: float = 100.0,
               progress: Any = None) -> dict[str, Any]:
    tables = {bus_type: calibration} if calibration is not None else None
    collected: list[Pass] = []
    if network is None:
        matcher = AlongTrackMatcher(interval_m, id_format="at-{k:05d}")
        factory = lambda _net: matcher  # noqa: E731
    else:
        factory = None
    stage = PipelineStage(network, tables, None, matcher_factory=factory, bus_types={bus_id: bus_type},
                          on_passes=collected.extend)
    _feed(stage, accel, gps, bus_id, progress)
    stage.flush()
    collected.sort(key=lambda p: (p.t_enter_s, p.segment_id))
    segs = getattr(stage.matcher, "segments", {}) or {}
    if network is not None:
        from pipeline.passes.stage import segments_from_network
        segs = {s.segment_id: s for s in segments_from_network(network)}
    rows = []
    for p in collected:
        s = segs.get(p.segment_id)
        rows.append({
            "start_m": s.chainage_from_m if s else math.nan, "end_m": s.chainage_to_m if s else math.nan,
            "segment_id": p.segment_id, "t_enter": p.t_enter_s, "t_exit": p.t_exit_s, "speed_kmh": p.speed_kmh,
            "bri_m_s2": p.bri_m_s2, "iri_m_per_km": p.iri_m_per_km, "flags": list(p.flags),
        })
    return {"passes": rows, "overall_a_wz_m_s2": stage.windowing.overall_a_wz(bus_id)}


def _feed(stage: PipelineStage, accel: AccelRun, gps: GpsRun, bus_id: str, progress: Any) -> None:
    """Interleave accel blocks and GPS fixes in event-time order (what a live bus would send)."""
    n = max(int(round(BLOCK_S * accel.rate_hz)), 1)
    starts = np.arange(0, accel.samples.size, n)
    t_blocks = accel.t0_s + starts / accel.rate_hz
    events = sorted([(float(t), 0, i) for i, t in enumerate(t_blocks)] + [(float(t), 1, i) for i, t in enumerate(gps.t_s)])
    w = stage.windowing
    for t, kind, i in events:
        if kind == 0:
            s = starts[i]
            w.add_accel(bus_id, accel.t0_s + s / accel.rate_hz, accel.rate_hz, accel.samples[s:s + n], seq=i)
            stage._commit(w.poll())
        else:
            stage._gps(bus_id, float(gps.t_s[i]), float(gps.lat[i]), float(gps.lon[i]), float(gps.speed_mps[i]), float(gps.hdop[i]))
        if progress is not None:
            progress.update(1)
