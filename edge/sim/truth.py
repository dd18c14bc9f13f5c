"""Ground truth of a simulated run: true IRI per segment, true BRI per pass, and everything to redo it.

* **IRI** of a pass (``path_iri``): the golden car (``pipeline.science.iri``, ASTM E1926) run
  continuously along the road the bus drove — the hidden profiles of the sections of its itinerary,
  joined as it drives them — started ``PATH_LEAD_M`` before the segment (the standard's 11 m
  initialisation happens there, its transient has died out at the segment) and averaged over the
  segment: a profiler's continuous run, as a road authority's fixed-interval IRI is computed.
* **IRI** of a segment: the median of its full, non-warm-up passes' IRI (passes over the same
  approach share one value: the median is the run along the approach most passes take); a segment
  without such passes: the golden car over its section's profile run from the section's start
  (``segment_iri``, also written as ``iri_section_run_m_per_km``: the convention before, which
  restarts the car at every section start and so ignores the junction and the road before it).
* **BRI** of a pass: the W_k-weighted RMS (``pipeline.science.wk.WkFilter``, state carried through
  the whole run exactly as a real bus's filter would be) of the *noise-free* seat acceleration at
  the output rate, over the samples whose true time lies in [true entry, true exit) of the segment.
  Entry/exit are when the bus's chainage crosses the segment's edges (the rear-axle seat position).
* Files (see docs/simulator.md): ``params.json``, ``routes.json``, ``segments.csv``,
  ``passes.csv``, ``sections.csv``, ``buses.csv``.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from busride.core.output import neutralise_cell
from busride.pipeline.science.iri import bin_means, iri_intervals, rectified_slope


@dataclass
class PassPlan:
    """The segment passes of one bus over the run, known up front from its speed profile."""

    segment_id: list[str]
    section_id: list[str]
    t_enter: np.ndarray          # true time, s
    t_exit: np.ndarray
    full: np.ndarray             # bool: the bus drove the whole segment (not started inside it)
    length_m: np.ndarray = field(default_factory=lambda: np.zeros(0))            # driven length of the pass
    k_enter: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))   # output-sample indices
    k_exit: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    kc: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))        # sorted unique crossing indices
    pc: np.ndarray = field(default_factory=lambda: np.zeros(0))                  # Σ a_w² before each of kc


class BriAccumulator:
    """Prefix sums of a_w² per bus, captured at the pass boundaries as blocks stream through."""

    def __init__(self, plans: list[PassPlan], sample_rate_true: np.ndarray) -> None:
        self.plans = plans
        self._run = np.zeros(len(plans))
        for p, r in zip(plans, sample_rate_true):
            p.k_enter = np.ceil(p.t_enter * r - 1e-9).astype(np.int64)
            p.k_exit = np.ceil(p.t_exit * r - 1e-9).astype(np.int64)
            p.kc = np.unique(np.concatenate([p.k_enter, p.k_exit]))
            p.pc = np.full(p.kc.size, np.nan)

    def add(self, k0: int, aw: np.ndarray) -> None:
        """Weighted noise-free acceleration of all buses for output samples k0 … k0+n−1."""
        n = aw.shape[1]
        cs = np.concatenate([np.zeros((aw.shape[0], 1)), np.cumsum(aw * aw, axis=1)], axis=1)
        for b, p in enumerate(self.plans):
            lo = np.searchsorted(p.kc, k0, "left")
            hi = np.searchsorted(p.kc, k0 + n, "right")
            if hi > lo:
                p.pc[lo:hi] = self._run[b] + cs[b, p.kc[lo:hi] - k0]
        self._run += cs[:, -1]

    def bri(self, b: int) -> np.ndarray:
        p = self.plans[b]
        e = p.pc[np.searchsorted(p.kc, p.k_exit)] - p.pc[np.searchsorted(p.kc, p.k_enter)]
        n = (p.k_exit - p.k_enter).astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(n > 0, np.sqrt(np.maximum(e, 0.0) / n), np.nan)


def segment_iri(elev: np.ndarray, dx: float, edges: list[tuple[float, float]]) -> list[float]:
    """IRI (m/km) of each (chainage_from, chainage_to) range of one section's profile.

    Edges are rounded to the micrometre first: network chainages carry float noise (99.99999999998
    for 100 m) and a golden-car step sits exactly on every whole 25 mm, so without rounding a step
    on the edge would flip between neighbouring segments."""
    res = iri_intervals(elev, dx, 100.0)
    # One binning over all edges (the segments tile the section): bins are [a, b) except the last,
    # which is closed, exactly as iri_intervals bins its intervals.
    e = np.round(np.array([a for a, _ in edges] + [edges[-1][1]]), 6)
    means, count = bin_means(res.rectified_slope, res.positions_m, e)
    return [float(1000.0 * m) if c > 0 else float("nan") for m, c in zip(means, count)]


#: Run-in of a pass's golden car before the segment: the 11 m initialisation plus ≫ the car's
#: transient (its body mode decays by e within ≈ 7 m at 80 km/h).
PATH_LEAD_M = 60.0
PATH_DX_M = 0.025


def path_iri(elevation_at: Callable[[np.ndarray], np.ndarray], s_from: float, s_to: float, *,
             lead_m: float = PATH_LEAD_M, dx_m: float = PATH_DX_M, s_min: float = 0.0) -> float:
    """IRI (m/km) of [s_from, s_to) along a path: the golden car run continuously over the path's
    elevation ``elevation_at(s)`` from ``lead_m`` before ``s_from`` (not before ``s_min``, where the
    path starts). NaN for an empty range."""
    if not s_to > s_from:
        return float("nan")
    s0 = max(s_from - lead_m, s_min)
    s = s0 + np.arange(int(np.floor((s_to - s0) / dx_m + 1e-9)) + 2) * dx_m
    rs, pos = rectified_slope(elevation_at(s), dx_m)
    means, count = bin_means(rs, pos + s0, np.array([s_from, s_to]))
    return float(1000.0 * means[0]) if count[0] > 0 else float("nan")


def write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in rows:
            # text cells neutralised against spreadsheet formulas, as every CSV busride writes (docs/exports.md)
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else neutralise_cell(v) if isinstance(v, str) else v)
                        for k, v in r.items()})


def write_json(path: Path, obj: object) -> None:
    path.write_text(json.dumps(obj, indent=1, sort_keys=True, default=_default) + "\n")


def _default(o: object) -> object:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")
