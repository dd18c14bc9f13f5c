"""ArchiveWriter: chunked, compressed, rotating MCAP files that a crash cannot corrupt silently.

Durability model (docs/archive.md): messages go into the open chunk in memory; ``flush_durable()``
closes that chunk (mcap ``Writer.flush``: chunk record + message indexes written to the stream),
flushes Python's buffer and ``os.fsync``s the file (and, for a new file, its directory). Everything
written before the call is then on disk in complete, CRC-protected chunks; the caller (ingest)
confirms exactly those writes. A crash loses at most what was written after the last
``flush_durable`` — never a confirmed message — and leaves a file without a summary, which
`recover_directory` rewrites at the next start.

The writer knows MCAP, not the wire: callers give it topic, schema, encoding and payload bytes.
"""

from __future__ import annotations

import fcntl
import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Callable, Mapping

from mcap.writer import CompressionType, Writer

from busride.core.errors import BusrideError
from busride.storage.archive import records
from busride.storage.archive.packed import use_packed_chunks
from busride.storage.archive.recovery import RecoveryReport, recover_directory

log = logging.getLogger(__name__)

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
PROFILE = ""  # protobuf channels need no ROS profile; Foxglove reads schema encoding "protobuf"
LIBRARY = "busride-archive/1"
LOCK_FILE = ".archive.lock"


class ArchiveBusy(BusrideError, RuntimeError):
    """Another ArchiveWriter (process) holds the directory."""


def fsync_dir(path: Path) -> None:
    """Make a new/renamed directory entry durable (POSIX: fsync the directory)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@dataclass
class _OpenFile:
    path: Path
    stream: BinaryIO
    writer: Writer
    opened_s: float
    schemas: dict
    channels: dict
    messages: int = 0
    synced_once: bool = False


class ArchiveWriter:
    """Writes messages into ``directory/<prefix>-<UTC time>-<n>.mcap``, rotating by time and size.

    Not thread-safe: one thread (the ingest worker) owns it. ``write`` returns a running write
    number; after ``flush_durable()`` returns N, writes numbered < N are durable.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        *,
        rotate_s: float = 3600.0,
        rotate_mb: float = 256.0,
        chunk_size: int = 128 * 1024,
        compression: str = "zstd",
        prefix: str = "busride",
        clock: Callable[[], float] = time.time,
        recover: bool = True,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, not {compression!r}")
        if rotate_s <= 0 or rotate_mb <= 0 or chunk_size <= 0:
            raise ValueError("rotate_s, rotate_mb and chunk_size must be positive")
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.rotate_s = float(rotate_s)
        self.rotate_bytes = int(rotate_mb * 1024 * 1024)
        self.chunk_size = int(chunk_size)
        self.compression = compression
        self.prefix = prefix
        self._clock = clock
        self._file: _OpenFile | None = None
        self._written = 0  # writes so far (all files)
        self._durable = 0  # writes known to be on disk
        self._serial = 0
        self.files: list[Path] = []  # files this writer created, in order
        # One writer per directory: a second one would "recover" the first one's open file.
        self._lock = open(self.directory / LOCK_FILE, "a")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock.close()
            raise ArchiveBusy(f"{self.directory}: archive is in use by another writer (lock {LOCK_FILE})") from None
        self.recovered: list[RecoveryReport] = recover_directory(self.directory) if recover else []

    # -- public API ----------------------------------------------------------------------------

    @property
    def current_path(self) -> Path | None:
        return self._file.path if self._file else None

    @property
    def written(self) -> int:
        return self._written

    @property
    def durable(self) -> int:
        return self._durable

    def write(
        self,
        topic: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        payload: bytes,
        sequence: int,
        publish_time_ns: int,
        log_time_ns: int,
        channel_metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Append one message; returns its write number. The payload bytes are stored unchanged."""
        self.maybe_rotate()
        f = self._open()
        schema_key = (schema_name, schema_encoding, bytes(schema_data))
        schema_id = f.schemas.get(schema_key)
        if schema_id is None:
            schema_id = f.writer.register_schema(schema_name, schema_encoding, bytes(schema_data))
            f.schemas[schema_key] = schema_id
        # metadata is part of a channel's identity: one topic carries a channel per spool epoch
        channel_key = (topic, message_encoding, schema_id, tuple(sorted((channel_metadata or {}).items())))
        channel_id = f.channels.get(channel_key)
        if channel_id is None:
            channel_id = f.writer.register_channel(topic, message_encoding, schema_id, dict(channel_metadata or {}))
            f.channels[channel_key] = channel_id
        # MCAP sequence is uint32: wire seqs beyond that wrap here (the reader recovers them from
        # the payload if ever needed); 2^32 blocks is > 180 years of one stream at 0.75 blocks/s.
        f.writer.add_message(channel_id, int(log_time_ns), bytes(payload), int(publish_time_ns), int(sequence) & 0xFFFFFFFF)
        f.messages += 1
        n = self._written
        self._written += 1
        return n

    def write_quarantine(self, key: str, reason: str, detail: str, payload: bytes, attachment: bytes | None, log_time_ns: int,
                         *, payload_length: int | None = None, payload_sha256: bytes = b"", truncated: bool = False,
                         count: int = 1) -> int:
        """Keep rejected input: the raw bytes (or, ``truncated``, their head: ingest's quarantine keeps a few
        KiB plus the original length and sha256), the reason code, a detail line and how many it stands for."""
        rec = records.Quarantined(
            key=key[:500],
            reason=reason,
            detail=detail[:500],
            payload=bytes(payload),
            attachment=bytes(attachment or b""),
            has_attachment=attachment is not None,
            receive_time_ns=int(log_time_ns),
            payload_length=len(payload) if payload_length is None else int(payload_length),
            payload_sha256=bytes(payload_sha256),
            truncated=bool(truncated),
            count=int(count),
        )
        return self.write(
            records.QUARANTINE_TOPIC, records.QUARANTINE_SCHEMA, "protobuf", records.schema_data(), "protobuf",
            rec.SerializeToString(), 0, int(log_time_ns), int(log_time_ns), {"kind": "quarantine"},
        )

    def write_gap(self, fleet: str, bus: str, stream: str, first_seq: int, last_seq: int, reason: str,
                  detected_ns: int, t_before_ns: int = 0, t_after_ns: int = 0, epoch: int = 0) -> int:
        """Record sequence numbers that nothing recovered (publish_time = 1 ns after the event time before the gap)."""
        rec = records.Gap(fleet=fleet, bus=bus, stream=stream, first_seq=int(first_seq), last_seq=int(last_seq), reason=reason,
                          detected_ns=int(detected_ns), t_before_ns=int(t_before_ns), t_after_ns=int(t_after_ns),
                          epoch=int(epoch))
        # publish_time just after the last message before the gap: event-time order puts it there
        publish = int(t_before_ns) + 1 if t_before_ns else int(detected_ns)
        return self.write(
            records.GAPS_TOPIC, records.GAP_SCHEMA, "protobuf", records.schema_data(), "protobuf",
            rec.SerializeToString(), 0, publish, int(detected_ns), {"kind": "gaps"},
        )

    def flush_durable(self) -> int:
        """Finish the open chunk, flush and fsync. Returns the number of writes now durable."""
        f = self._file
        if f is not None:
            f.writer.flush()  # finalizes the chunk in progress and flushes the Python buffer
            os.fsync(f.stream.fileno())
            if not f.synced_once:
                fsync_dir(self.directory)
                f.synced_once = True
        self._durable = self._written
        return self._durable

    def maybe_rotate(self) -> bool:
        """Close the open file when it is older than rotate_s or larger than rotate_mb."""
        f = self._file
        if f is None:
            return False
        too_old = self._clock() - f.opened_s >= self.rotate_s
        too_big = f.stream.tell() >= self.rotate_bytes
        if too_old or too_big:
            log.info("rotating %s (%s, %d messages)", f.path.name, "age" if too_old else "size", f.messages)
            self._finish()
            return True
        return False

    def close(self) -> None:
        """Write the summary and footer of the open file and fsync it (clean shutdown)."""
        self._finish()
        self._release_lock()

    def _release_lock(self) -> None:
        if self._lock is not None and not self._lock.closed:
            self._lock.close()  # closing the descriptor drops the flock

    def __enter__(self) -> "ArchiveWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- private -------------------------------------------------------------------------------

    def _new_path(self) -> Path:
        now = self._clock()
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime(now)) + f"{int((now % 1) * 1000):03d}Z"
        while True:
            self._serial += 1
            path = self.directory / f"{self.prefix}-{stamp}-{self._serial:04d}.mcap"
            if not path.exists():
                return path

    def _open(self) -> _OpenFile:
        if self._file is None:
            path = self._new_path()
            stream = open(path, "xb", buffering=1024 * 1024)
            writer = Writer(stream, chunk_size=self.chunk_size, compression=_COMPRESSION[self.compression])
            use_packed_chunks(writer)  # the same bytes, the Message record in one struct.pack
            writer.start(profile=PROFILE, library=LIBRARY)
            self._file = _OpenFile(path, stream, writer, self._clock(), {}, {})
            self.files.append(path)
            log.info("archive file %s opened", path)
        return self._file

    def _finish(self) -> None:
        f = self._file
        if f is None:
            return
        self._file = None
        f.writer.finish()
        f.stream.flush()
        os.fsync(f.stream.fileno())
        f.stream.close()
        fsync_dir(self.directory)
        self._durable = self._written
