"""Plain metric polylines: cumulative length, position and heading at a distance along them.

Kept free of any network model so routes given as bare polylines (GTFS shapes, LTA GeoJSON lines)
and the sections of a real network share one set of helpers.
"""

from __future__ import annotations

import numpy as np


def clean(xy: np.ndarray) -> np.ndarray:
    """(n, 2) float array without repeated consecutive vertices (zero-length steps)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    if len(xy) < 2:
        return xy
    keep = np.concatenate(([True], np.hypot(*np.diff(xy, axis=0).T) > 1e-9))
    return xy[keep]


def cumlen(xy: np.ndarray) -> np.ndarray:
    """Distance from the first vertex to each vertex (m)."""
    d = np.hypot(*np.diff(xy, axis=0).T)
    return np.concatenate(([0.0], np.cumsum(d)))


def point_at(xy: np.ndarray, cl: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (x, y) at distances ``s`` along the polyline (clamped to its ends)."""
    s = np.clip(np.asarray(s, float), 0.0, cl[-1])
    return np.interp(s, cl, xy[:, 0]), np.interp(s, cl, xy[:, 1])


def heading_at(xy: np.ndarray, cl: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Heading (radians, math convention: 0 = +x east, counter-clockwise) of the step containing s."""
    s = np.clip(np.asarray(s, float), 0.0, cl[-1])
    i = np.clip(np.searchsorted(cl, s, side="right") - 1, 0, len(cl) - 2)
    d = xy[i + 1] - xy[i]
    return np.arctan2(d[..., 1], d[..., 0])


def sub_polyline(xy: np.ndarray, cl: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """The part of the polyline between distances s0 < s1, with interpolated end points."""
    inner = (cl > s0) & (cl < s1)
    x0, y0 = point_at(xy, cl, np.array([s0]))
    x1, y1 = point_at(xy, cl, np.array([s1]))
    return np.vstack([[x0[0], y0[0]], xy[inner], [x1[0], y1[0]]])


def densify(xy: np.ndarray, step_m: float) -> np.ndarray:
    """Points every ``step_m`` along the polyline (plus its last vertex)."""
    cl = cumlen(xy)
    s = np.arange(0.0, cl[-1], step_m)
    s = np.append(s, cl[-1])
    x, y = point_at(xy, cl, s)
    return np.column_stack([x, y])
