"""SeqSet against a plain Python set: the ranges are exactly the maximal runs of the set, whatever
the order of insertion (in order — the fast path —, reversed, with holes, duplicates)."""

from __future__ import annotations

import numpy as np

from busride.ingest.seqset import SeqSet


def _runs(xs: set[int]) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for x in sorted(xs):
        if out and x == out[-1][1] + 1:
            out[-1] = (out[-1][0], x)
        else:
            out.append((x, x))
    return out


def test_add_matches_a_set_in_any_order():
    rng = np.random.default_rng(5)
    for trial in range(40):
        seqs = list(range(1, 200))
        if trial % 4 == 1:
            seqs = seqs[::-1]
        elif trial % 4 == 2:
            rng.shuffle(seqs)
        elif trial % 4 == 3:   # in order with holes and re-sends (live traffic)
            seqs = [int(s) for s in seqs if rng.random() > 0.1] + [int(s) for s in rng.integers(1, 200, 30)]
        s, ref = SeqSet(), set()
        for x in seqs:
            assert s.add(x) == (x not in ref)
            ref.add(x)
            assert list(s.ranges()) == _runs(ref)
        assert all(x in s for x in ref) and 0 not in s and 200 not in s


def test_the_in_order_fast_path_joins_the_last_range_only():
    s = SeqSet([(1, 3), (10, 12)])
    assert s.add(13) and list(s.ranges()) == [(1, 3), (10, 13)]
    assert s.add(4) and list(s.ranges()) == [(1, 4), (10, 13)]
    assert not s.add(13) and not s.add(2)
    assert s.add(9) and list(s.ranges()) == [(1, 4), (9, 13)]
