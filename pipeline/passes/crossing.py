"""The crossing a map matcher hands to the windowing stage.

`pipeline.matching.Crossing` (branch `network`) has these fields; this local dataclass has the same
ones so the along-track survey matcher and the tests can make crossings without that branch. The
windowing stage reads crossings by attribute (duck typing), so either class works.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Crossing:
    bus_id: str
    segment_id: str
    t_enter_s: float
    t_exit_s: float
    sigma_enter_s: float = 0.0
    sigma_exit_s: float = 0.0
    mean_speed_mps: float = float("nan")
    n_fixes: int = 0
    gps_quality: float = 1.0  # 0 (useless) … 1 (good)
    complete: bool = True  # False: the bus entered or left mid-segment (matcher lost/regained track)
