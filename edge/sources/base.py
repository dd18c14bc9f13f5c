"""What every sensor source yields, whatever it reads (simulator, recorded file, line protocol).

A source is an iterator of `AccelChunk` and `GpsFix` records in bus-clock order per bus. The
publisher batches chunks into wire blocks, numbers them and sends them; nothing here knows Zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Protocol, Union

import numpy as np


@dataclass(frozen=True)
class AccelChunk:
    """Uniformly sampled vertical seat acceleration of one bus, starting at ``t0_ns`` (bus clock)."""

    bus_id: str
    t0_ns: int
    rate_hz: float
    samples: np.ndarray  # float32 (n,), m/s², vertical, gravity removed unless gravity_included
    gravity_included: bool = False
    sensor_id: str = "seat0"


@dataclass(frozen=True)
class GpsFix:
    """One GNSS fix of one bus (bus clock). NaN speed/course/hdop mean 'not reported'."""

    bus_id: str
    t_ns: int
    lat_deg: float
    lon_deg: float
    alt_m: float = float("nan")
    speed_mps: float = float("nan")
    course_deg: float = float("nan")
    hdop: float = float("nan")


Record = Union[AccelChunk, GpsFix]


class Source(Protocol):
    """Anything that yields records; ``close()`` releases files/ports. Sources must be restartable
    only where documented (the simulator is deterministic per seed)."""

    def __iter__(self) -> Iterator[Record]: ...

    def close(self) -> None: ...
