"""A set of sequence numbers stored as sorted disjoint inclusive ranges.

Per-stream dedupe state must stay small however long a bus runs: in-order traffic is one range
(the high-water mark), every hole adds one. Membership and insertion are O(log n) in the number of
ranges (bisect), serialisation is the range list.
"""

from __future__ import annotations

import bisect
from typing import Iterable, Iterator


class SeqSet:
    __slots__ = ("_lo", "_hi")

    def __init__(self, ranges: Iterable[Iterable[int]] = ()) -> None:
        self._lo: list[int] = []
        self._hi: list[int] = []
        for a, b in ranges:
            self.add_range(int(a), int(b))

    def __contains__(self, seq: int) -> bool:
        i = bisect.bisect_right(self._lo, seq) - 1
        return i >= 0 and seq <= self._hi[i]

    def __len__(self) -> int:  # number of ranges, not of seqs
        return len(self._lo)

    def __bool__(self) -> bool:
        return bool(self._lo)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SeqSet) and self._lo == other._lo and self._hi == other._hi

    def __repr__(self) -> str:
        return f"SeqSet({self.ranges()!r})"

    def count(self) -> int:
        return sum(h - l + 1 for l, h in zip(self._lo, self._hi))

    def add(self, seq: int) -> bool:
        """Add one seq; returns False when it was already present."""
        hi = self._hi
        if hi and seq == hi[-1] + 1:   # in-order traffic: extend the last range (no bisect, no slicing)
            hi[-1] = seq
            return True
        if seq in self:
            return False
        self.add_range(seq, seq)
        return True

    def add_range(self, a: int, b: int) -> None:
        if b < a:
            return
        i = bisect.bisect_left(self._hi, a - 1)  # first range that could touch [a, b]
        j = i
        while j < len(self._lo) and self._lo[j] <= b + 1:
            a = min(a, self._lo[j])
            b = max(b, self._hi[j])
            j += 1
        self._lo[i:j] = [a]
        self._hi[i:j] = [b]

    def range_containing(self, seq: int) -> tuple[int, int] | None:
        i = bisect.bisect_right(self._lo, seq) - 1
        if i >= 0 and seq <= self._hi[i]:
            return self._lo[i], self._hi[i]
        return None

    def next_at_or_above(self, seq: int) -> int | None:
        """Smallest member >= seq."""
        if seq in self:
            return seq
        i = bisect.bisect_right(self._lo, seq)
        return self._lo[i] if i < len(self._lo) else None

    def missing_within(self, a: int, b: int) -> list[tuple[int, int]]:
        """The sub-ranges of [a, b] that are not in the set."""
        out = []
        cur = a
        i = max(0, bisect.bisect_right(self._lo, a) - 1)
        while cur <= b and i < len(self._lo):
            lo, hi = self._lo[i], self._hi[i]
            if hi < cur:
                i += 1
                continue
            if lo > b:
                break
            if lo > cur:
                out.append((cur, lo - 1))
            cur = max(cur, hi + 1)
            i += 1
        if cur <= b:
            out.append((cur, b))
        return out

    @property
    def max(self) -> int | None:
        return self._hi[-1] if self._hi else None

    @property
    def min(self) -> int | None:
        return self._lo[0] if self._lo else None

    def prefix_end(self, start: int = 1) -> int:
        """Largest n such that every seq in [start, n] is present (start - 1 if none)."""
        r = self.range_containing(start)
        return r[1] if r else start - 1

    def ranges(self) -> list[tuple[int, int]]:
        return list(zip(self._lo, self._hi))

    def __iter__(self) -> Iterator[tuple[int, int]]:
        return iter(self.ranges())

    def union(self, other: "SeqSet") -> "SeqSet":
        out = SeqSet(self.ranges())
        for a, b in other.ranges():
            out.add_range(a, b)
        return out

    @staticmethod
    def from_seqs(seqs: Iterable[int]) -> "SeqSet":
        s = SeqSet()
        for q in sorted(set(seqs)):
            if s._hi and s._hi[-1] == q - 1:
                s._hi[-1] = q
            else:
                s.add_range(q, q)
        return s
