"""bench/fleet_traffic.py: the benchmark's buses drive their traces there and back, so a step
longer than a trace measures a moving fleet (a parked bus keeps the windowing's whole retention
window of samples, which made the memory-plateau step measure parked buses)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

import fleet_traffic as ft  # noqa: E402

from busride import wire  # noqa: E402


def test_the_index_goes_there_and_back_without_repeating_or_skipping_a_fix() -> None:
    n = 5
    got = [ft.trace_index(n, i) for i in range(2 * (n - 1) * 2 + 1)]
    assert [k for k, _ in got] == [0, 1, 2, 3, 4, 3, 2, 1, 0, 1, 2, 3, 4, 3, 2, 1, 0]
    assert [b for _, b in got[:9]] == [False] * 5 + [True] * 3 + [False]   # the end fixes count as forward
    assert ft.trace_index(1, 7) == (0, False)


def test_a_fix_on_the_way_back_is_the_same_place_heading_the_other_way() -> None:
    tr = ft.Trace(lat=np.array([1.35, 1.351, 1.352]), lon=np.array([103.87, 103.871, 103.872]),
                  speed=np.array([9.0, 8.0, 7.0]), course=np.array([45.0, 45.0, 45.0]))
    t = 1_800_000_000_000_000_000
    assert ft.gps_payload(tr, 1, "b00001", 2, t) == wire.encode_gps("b00001", 2, t, 1.351, 103.871, speed_mps=8.0,
                                                                    course_deg=45.0, hdop=0.9)
    assert ft.gps_payload(tr, 3, "b00001", 4, t) == wire.encode_gps("b00001", 4, t, 1.351, 103.871, speed_mps=8.0,
                                                                    course_deg=225.0, hdop=0.9)
