"""Deterministic random streams keyed by names, so results never depend on iteration order.

Every random quantity of the simulator is drawn from a generator derived from the run's seed and a
*stable* key (a section id, a bus index, a junction id …), never from one shared stream: adding a
bus, reordering routes or generating a section's surface later does not change any other draw.
Python's ``hash()`` is salted per process, so keys are hashed with BLAKE2 instead.
"""

from __future__ import annotations

import hashlib

import numpy as np


def key_int(*keys: object) -> int:
    """A stable 64-bit integer for a tuple of keys (strings/ints), equal in every process."""
    h = hashlib.blake2b(digest_size=8)
    for k in keys:
        h.update(repr(k).encode())
        h.update(b"\x1f")
    return int.from_bytes(h.digest(), "little")


def rng_for(seed: int, *keys: object) -> np.random.Generator:
    """The generator for ``keys`` under ``seed`` (PCG64 through a SeedSequence)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFFFFFFFFFF, key_int(*keys)]))
