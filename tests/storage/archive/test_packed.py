"""The packed Message record: whole MCAP files byte for byte those of mcap's own writer."""

from __future__ import annotations

import io

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from busride.storage.archive.packed import PackedChunkBuilder, use_packed_chunks


def _file(packed: bool, compression: CompressionType, chunk_size: int, seed: int) -> tuple[bytes, bool]:
    rng = np.random.default_rng(seed)
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size, compression=compression)
    used = use_packed_chunks(w) if packed else False
    w.start(profile="", library="test")
    schema = w.register_schema("s", "protobuf", b"\x01\x02")
    channels = [w.register_channel(f"/t/{i}", "protobuf", schema, {"bus": f"b{i}"}) for i in range(5)]
    t = 1_798_000_000_000_000_000
    for k in range(3000):
        t += int(rng.integers(-2_000_000, 50_000_000))     # out of order now and then
        data = rng.bytes(int(rng.choice([0, 1, 40, 3066, 9000])))
        w.add_message(int(rng.choice(channels)), t, data, t + int(rng.integers(0, 10**9)), int(rng.integers(0, 2**32)))
        if k % 700 == 0:
            w.flush()                                    # ingest's durable flush: a chunk ends here
            if k == 1400:
                channels.append(w.register_channel("/t/late", "protobuf", schema, {}))
    w.finish()
    return buf.getvalue(), used


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.NONE])
@pytest.mark.parametrize("chunk_size", [1024, 128 * 1024])
def test_packed_records_write_the_same_file_as_mcap(compression, chunk_size):
    stock, _ = _file(False, compression, chunk_size, seed=7)
    packed, used = _file(True, compression, chunk_size, seed=7)
    assert used, "the installed mcap no longer has the layout use_packed_chunks expects"
    assert packed == stock
    msgs = list(make_reader(io.BytesIO(packed)).iter_messages())
    assert len(msgs) == 3000


def test_an_unexpected_writer_is_left_alone():
    w = Writer(io.BytesIO(), use_chunking=False)   # no chunking: no chunk builder to replace
    assert not use_packed_chunks(w)
    w2 = Writer(io.BytesIO())
    assert use_packed_chunks(w2) and not use_packed_chunks(w2)   # already packed: not replaced twice
    assert isinstance(w2._Writer__chunk_builder, PackedChunkBuilder)
