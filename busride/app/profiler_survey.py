"""The demo's simulated profiler survey: the outside reference that anchors each group of buses.

A group of buses that shares no segment with the rest of the fleet (a route group on its own roads)
can only be anchored to its own median bus, and that bus's reading — its sensor gain and what its
seat's mechanics add on those roads — is then the whole group's error (docs/estimators.md: an
isolated group of light seats reads ≈ 5 % high together). A road authority removes it the way it
calibrates any probe: a class-1 profiler measures a few segments the group drives
(`busride calibrate fleet --survey FILE`). Here the simulator plays the profiler: per group,
``per_group`` segments drawn at random (seeded) among the ≥ 80 m segments with at least
``min_passes`` usable passes of the group's buses, each surveyed IRI the true IRI × e^N(0, rel_se).
The surveyed segments are left out of the accuracy rows (they are the reference, not a result).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from busride.app.accuracy import read_truth_segments
from busride.core.csvinput import DEFAULT_SURVEY_SE

SURVEY_MIN_LENGTH_M = 80.0


def simulate_survey(store: Any, truth_dir: str | Path, groups: Mapping[str, int], per_group: int, *, seed: int,
                    rel_se: float = DEFAULT_SURVEY_SE, min_passes: int = 2) -> dict[str, float]:
    """{segment id: surveyed IRI} — ``per_group`` segments of every group of buses (module doc)."""
    truth = read_truth_segments(truth_dir)
    lengths = {s.segment_id: float(s.length_m) for s in store.segments()}
    counts: dict[tuple[int, str], int] = {}
    for p in store.passes(usable_only=True):
        if p.bus_id in groups:
            key = (groups[p.bus_id], p.segment_id)
            counts[key] = counts.get(key, 0) + 1
    rng = np.random.default_rng([seed, 8608])
    out: dict[str, float] = {}
    for k in sorted(set(groups.values())):
        cand = sorted(sid for (g, sid), n in counts.items() if g == k and n >= min_passes and sid in truth
                      and lengths.get(sid, 0.0) >= SURVEY_MIN_LENGTH_M and math.isfinite(truth[sid]) and truth[sid] > 0)
        for sid in rng.permutation(cand)[:per_group]:
            out[str(sid)] = float(truth[sid] * math.exp(rng.normal(0.0, rel_se)))
    return out


def write_survey(path: Path, survey: Mapping[str, float]) -> None:
    """The survey as `busride calibrate --survey` reads it: ``segment_id,iri_m_per_km``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["segment_id", "iri_m_per_km"])
        for sid in sorted(survey):
            w.writerow([sid, f"{survey[sid]:.4f}"])
