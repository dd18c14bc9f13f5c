"""Stream identity: is this (bus, stream, epoch, seq, t) plausibly the next piece of a real stream?

A message's *identity* is its place in a stream: (fleet, bus, stream, epoch, seq) and the event
time that must grow with seq. Ingest used to believe whatever identity the first accepted message
claimed, so one forged or broken message (a seq far ahead, an old time) moved the stream's state
and every later genuine message looked wrong — and was confirmed, i.e. deleted from the bus. Here a
message is judged against what the stream has *recently* shown:

* ``seq_implausible`` — seq more than `SEQ_WINDOW` ahead of the highest seq accepted so far.
* ``time_implausible`` — event time not strictly between the times of its nearest accepted
  neighbours in seq (among the last `RECENT` accepted seqs, and only neighbours within
  `SEQ_WINDOW`: a neighbour that far away says nothing, and this way a lone far-away message
  cannot rule out everything near the real stream).
* ``conflict`` — a seq already archived, with a different payload (sha256 differs).

An identity failure never changes the stream's state and is never confirmed: the message is
quarantined, the bus keeps it in its spool, so if ingest was the one that was wrong nothing is lost.

Memory per stream is bounded: `RECENT` entries of (seq, t_ns, 8-byte hash) in three flat 64-bit
arrays — 24 B an entry, 98 kB per stream at the default 4096 (evicted lowest seq first). A stream
reaches it after 4096 messages (68 min at one block per second); as Python objects (a sorted list
of ints and a dict of (t_ns, bytes) tuples) the same entries took ≈ 200 B each, ≈ 0.8 MB per stream
— more than the whole per-bus memory budget of issue 13 once a fleet had run for an hour.
"""

from __future__ import annotations

import bisect
import hashlib
from array import array
from dataclasses import dataclass, field

#: How far ahead of the stream's highest seq a message may be (an edge discards at most what its
#: spool cannot hold: ~1 block/s, so 100 000 is > a day of loss at one bus).
SEQ_WINDOW = 100_000
#: How many recently accepted seqs keep their time and payload hash.
RECENT = 4096

IDENTITY_REASONS = ("seq_implausible", "time_implausible", "conflict")


def payload_hash(payload: bytes) -> bytes:
    """The compact hash kept per recent seq: the first 8 bytes of the payload's sha256."""
    return hashlib.sha256(payload).digest()[:8]


def hex16(h: bytes) -> str:
    """How hashes appear in quarantine details: the first 16 hex digits of the sha256."""
    return h.hex()[:16]


@dataclass
class Recent:
    """The last `RECENT` accepted seqs of one stream with their event time and payload hash: three
    parallel flat arrays, sorted by seq (module doc: 24 B an entry)."""

    limit: int = RECENT
    seqs: array = field(default_factory=lambda: array("Q"))     # sorted (seq is a uint64 on the wire)
    times: array = field(default_factory=lambda: array("q"))    # t_ns of seqs[i]
    hashes: array = field(default_factory=lambda: array("q"))   # the 8-byte hash of seqs[i], as a signed int

    def _index(self, seq: int) -> int | None:
        i = bisect.bisect_left(self.seqs, seq)
        return i if i < len(self.seqs) and self.seqs[i] == seq else None

    def add(self, seq: int, t_ns: int, h: bytes) -> None:
        i = bisect.bisect_left(self.seqs, seq)
        if i < len(self.seqs) and self.seqs[i] == seq:
            return
        self.seqs.insert(i, seq)
        self.times.insert(i, t_ns)
        self.hashes.insert(i, int.from_bytes(h[:8].ljust(8, b"\0"), "big", signed=True))
        if len(self.seqs) > self.limit:
            for a in (self.seqs, self.times, self.hashes):
                a.pop(0)

    def __len__(self) -> int:
        return len(self.seqs)

    def hash_of(self, seq: int) -> bytes | None:
        i = self._index(seq)
        return None if i is None else self.hashes[i].to_bytes(8, "big", signed=True)

    def time_of(self, seq: int) -> int | None:
        """The event time of ``seq`` if it is among the recent ones."""
        i = self._index(seq)
        return None if i is None else self.times[i]

    def neighbours(self, seq: int) -> tuple[tuple[int, int] | None, tuple[int, int] | None]:
        """((seq, t) of the nearest recent seq below, the nearest above), each None if absent."""
        i = bisect.bisect_left(self.seqs, seq)
        j = i + 1 if i < len(self.seqs) and self.seqs[i] == seq else i
        return ((self.seqs[i - 1], self.times[i - 1]) if i > 0 else None,
                (self.seqs[j], self.times[j]) if j < len(self.seqs) else None)


def implausible(recent: Recent, highest: int | None, seq: int, t_ns: int, *, window: int = SEQ_WINDOW,
                check_time: bool = True) -> tuple[str, str] | None:
    """(reason, detail) when (seq, t_ns) does not fit the stream, else None. ``highest``: the highest
    seq the stream has accepted (None: nothing yet — any first seq is plausible). ``check_time``
    False for status (latest wins: its times need not grow)."""
    if highest is not None and seq > highest + window:
        return "seq_implausible", f"seq {seq} is {seq - highest} ahead of the stream's highest {highest} (window {window})"
    if not check_time:
        return None
    below, above = recent.neighbours(seq)
    if below is not None and seq - below[0] <= window and t_ns <= below[1]:
        return "time_implausible", f"seq {seq}: t {t_ns} not after seq {below[0]}'s {below[1]} ({(t_ns - below[1]) / 1e9:+.3f} s)"
    if above is not None and above[0] - seq <= window and t_ns >= above[1]:
        return "time_implausible", f"seq {seq}: t {t_ns} not before seq {above[0]}'s {above[1]} ({(t_ns - above[1]) / 1e9:+.3f} s)"
    return None
