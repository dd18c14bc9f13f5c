"""`ingest.streams.Recent`: the recent seqs of a stream, their times and payload hashes, in bounded
flat arrays (the identity checks of test_identity.py run on it end to end)."""

from __future__ import annotations

from busride.ingest.streams import RECENT, Recent, implausible, payload_hash


def test_recent_keeps_the_last_seqs_in_order_with_their_time_and_hash():
    r = Recent()
    for seq in [*range(1, 5001, 2), *range(2, 5001, 2)]:          # odd seqs first, then the even ones fill in
        r.add(seq, seq * 10**9, payload_hash(b"%d" % seq))
    assert len(r) == RECENT and list(r.seqs) == list(range(5000 - RECENT + 1, 5001))   # lowest seqs evicted
    assert r.time_of(5000) == 5000 * 10**9 and r.time_of(1) is None
    assert r.hash_of(4321) == payload_hash(b"4321") and r.hash_of(3) is None
    assert r.neighbours(4321) == ((4320, 4320 * 10**9), (4322, 4322 * 10**9))
    assert r.neighbours(10**6) == ((5000, 5000 * 10**9), None)
    r.add(4321, 1, b"\xff" * 8)                                      # a seq already there: unchanged
    assert r.time_of(4321) == 4321 * 10**9 and r.hash_of(4321) == payload_hash(b"4321")
    # 24 B an entry: the three arrays of a full stream within 100 kB (+ the arrays' slack)
    assert sum(a.itemsize * len(a) for a in (r.seqs, r.times, r.hashes)) == 24 * RECENT


def test_a_seq_at_the_top_of_uint64_and_a_high_hash_byte_round_trip():
    r = Recent()
    top = 2**64 - 1
    h = b"\xff\x00" * 4
    r.add(top, 7, h)
    assert r.hash_of(top) == h and r.time_of(top) == 7
    assert implausible(r, top, top - 1, 8) is not None        # time not before its successor's
    assert implausible(r, top, top - 1, 6) is None
