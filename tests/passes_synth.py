"""Synthetic bus runs for the passes tests: a bus on a straight east-west line (WGS84 near
Singapore), speed profile with optional stops/braking, seat acceleration whose RMS depends on the
position (rougher road = larger amplitude). Deterministic per seed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

M_PER_DEG_LAT = 111195.0  # mean-Earth-radius haversine metres per degree of latitude
LAT0, LON0 = 1.30, 103.80


@dataclass
class Run:
    t_accel: np.ndarray
    accel: np.ndarray
    fs: float
    t_gps: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    speed: np.ndarray
    dist: np.ndarray  # distance along track at t_gps


def make_run(duration_s: float = 120.0, speed_mps: float = 10.0, fs: float = 100.0, seed: int = 0,
             stop_at_s: tuple[float, float] | None = None, brake_at_s: float | None = None,
             roughness=lambda x: 0.3 + 0.002 * (x % 500.0), t0: float = 1_700_000_000.0) -> Run:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / fs)
    v = np.full(t.size, speed_mps)
    if stop_at_s is not None:  # decelerate at 1 m/s², stand, accelerate at 1 m/s²
        a, b = stop_at_s
        ramp = speed_mps / 1.0
        v = np.where((t >= a - ramp) & (t < a), speed_mps - (t - (a - ramp)) * 1.0, v)
        v = np.where((t >= a) & (t < b), 0.0, v)
        v = np.where((t >= b) & (t < b + ramp), (t - b) * 1.0, v)
    if brake_at_s is not None:  # a hard stop-and-go: 4 m/s² down to 2 m/s, then back up at 1 m/s²
        a = brake_at_s
        dv = speed_mps - 2.0
        v = np.where((t >= a) & (t < a + dv / 4.0), speed_mps - (t - a) * 4.0, v)
        t1 = a + dv / 4.0
        v = np.where((t >= t1) & (t < t1 + dv), 2.0 + (t - t1) * 1.0, v)
    x = np.concatenate(([0.0], np.cumsum(v[:-1] / fs)))
    amp = roughness(x) * np.clip(v / max(speed_mps, 1e-9), 0.2, 1.0)
    acc = amp * rng.normal(0.0, 1.0, t.size) * 3.0
    tg = np.arange(0.0, duration_s, 1.0)
    ig = np.round(tg * fs).astype(int).clip(0, t.size - 1)
    return Run(t0 + t, acc.astype(np.float32), fs, t0 + tg, LAT0 + x[ig] / M_PER_DEG_LAT, np.full(tg.size, LON0), v[ig], x[ig])


def feed_blocks(w, bus: str, run: Run, block_s: float = 1.0, order=None, seq: bool = True) -> list:
    """Cut the accel into blocks; return the list of (t0, samples, seq) in ``order`` (indices)."""
    n = int(block_s * run.fs)
    blocks = [(float(run.t_accel[i]), run.accel[i:i + n], k) for k, i in enumerate(range(0, run.accel.size, n))]
    idx = range(len(blocks)) if order is None else order
    for k in idx:
        t0, x, s = blocks[k]
        w.add_accel(bus, t0, run.fs, x, seq=s + 1 if seq else None)  # wire seqs start at 1
    return blocks
