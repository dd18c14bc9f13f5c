"""Segment store: segments, passes and per-segment aggregates (SQLite by default).

`SegmentStoreProtocol` is the seam a server database implements; `SegmentStore` is the SQLite one.
"""

from storage.segments.model import PassRecord, SegmentRecord, AggregateRecord, PASS_COLUMNS
from storage.segments.protocol import SegmentStoreProtocol
from storage.segments.sqlite import SegmentStore, SCHEMA_VERSION

__all__ = [
    "AggregateRecord",
    "PASS_COLUMNS",
    "PassRecord",
    "SCHEMA_VERSION",
    "SegmentRecord",
    "SegmentStore",
    "SegmentStoreProtocol",
]
