"""Validation of the run's basic numbers, importable without numpy/scipy (the CLI checks first)."""

from __future__ import annotations

import math


def check_basic(n_buses: int, duration_s: float, rate_hz: float, chunk_s: float = 1.0, block_s: float = 10.0,
                noise_mps2: float = 0.0) -> None:
    """Raise ValueError naming the option when a basic parameter is unusable."""
    if not (isinstance(n_buses, int) and n_buses >= 1):
        raise ValueError(f"--buses must be at least 1, got {n_buses}")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"--duration must be positive seconds, got {duration_s}")
    if not (math.isfinite(rate_hz) and 50 <= rate_hz <= 5000 and float(rate_hz).is_integer()):
        raise ValueError(f"--rate must be a whole number of Hz in 50–5000, got {rate_hz}")
    n = chunk_s * rate_hz
    if not (chunk_s > 0 and abs(n - round(n)) < 1e-9):
        raise ValueError(f"chunk of {chunk_s} s is not a whole number of samples at {rate_hz:g} Hz")
    if block_s < chunk_s or abs(block_s / chunk_s - round(block_s / chunk_s)) > 1e-9:
        raise ValueError(f"block {block_s} s must be a whole number of {chunk_s} s chunks")
    if not (math.isfinite(noise_mps2) and noise_mps2 >= 0):
        raise ValueError(f"--noise must be ≥ 0 m/s², got {noise_mps2}")
