"""The MCAP Message record packed with one ``struct`` call: the same bytes as mcap's writer, cheaper.

mcap's pure-Python ``ChunkBuilder`` writes a Message record field by field (a placeholder length,
five ``struct.pack`` calls, a seek back to fill the length in): at a few thousand messages a
second that was half of `ArchiveWriter.write` and ≈ 3 % of an ingest worker's CPU (docs/performance.md).
`use_packed_chunks` gives an mcap ``Writer`` a builder whose ``add_message`` writes the same record
in one pack of its fixed header plus the payload — its length is known up front. Everything else
(schemas, channels, message indexes, the chunk record, compression, the summary) stays mcap's own.

It reaches into mcap's private attributes (the writer's chunk builder, the builder's buffer), so it
checks that they are what it expects and otherwise leaves the writer as it is; mcap is pinned, and
tests/storage/archive/test_packed.py compares whole files byte for byte with the stock writer.
"""

from __future__ import annotations

import io
import struct

from mcap._chunk_builder import ChunkBuilder
from mcap.opcode import Opcode
from mcap.records import Message, MessageIndex
from mcap.writer import Writer

# opcode, record length, channel id, sequence, log time, publish time (then the payload)
_HEADER = struct.Struct("<BQHIQQ")
_FIELDS = _HEADER.size - 9  # the record's length counts what follows opcode and length


class PackedChunkBuilder(ChunkBuilder):
    """mcap's ChunkBuilder with ``add_message`` writing the Message record in one piece."""

    def add_message(self, message: Message) -> None:
        t = message.log_time
        if self.num_messages == 0 or t < self.message_start_time:
            self.message_start_time = t
        if t > self.message_end_time:
            self.message_end_time = t
        cid = message.channel_id
        index = self.message_indices.get(cid)
        if index is None:
            index = self.message_indices[cid] = MessageIndex(channel_id=cid, records=[])
        buf = self.record_writer._buffer
        index.records.append((t, buf.tell()))
        self.num_messages += 1
        data = message.data
        buf.write(_HEADER.pack(Opcode.MESSAGE, _FIELDS + len(data), cid, message.sequence, t, message.publish_time))
        buf.write(data)


def use_packed_chunks(writer: Writer) -> bool:
    """Give ``writer`` (not started yet) a `PackedChunkBuilder`; False (nothing changed) if this mcap
    does not look as expected (no chunking, or another layout of its private attributes)."""
    current = getattr(writer, "_Writer__chunk_builder", None)
    if type(current) is not ChunkBuilder or current.num_messages or \
            not isinstance(getattr(current.record_writer, "_buffer", None), io.BytesIO):
        return False
    writer._Writer__chunk_builder = PackedChunkBuilder()  # type: ignore[attr-defined]
    return True
