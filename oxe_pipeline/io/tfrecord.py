"""TFRecord files without TensorFlow: read with CRC checks, write atomically.

Format (per record): uint64 length, uint32 masked CRC32C of the length, the bytes, uint32 masked
CRC32C of the bytes; little-endian. Reading needs no TensorFlow import (which costs ~13 s on this
machine class), so conversion, statistics and the CLI start fast. CRCs come from google-crc32c.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import struct
from collections.abc import Iterable, Iterator

import google_crc32c

from oxe_pipeline.core import files

_MASK_DELTA = 0xA282EAD8


class CorruptRecordError(ValueError):
    """A record whose length or data fails its CRC, or a file that ends inside a record."""

    def __init__(self, path: str, index: int, reason: str):
        self.path = path
        self.index = index
        self.reason = reason
        super().__init__(f"{os.path.basename(path)}: record {index}: {reason}")


def masked_crc(data: bytes) -> int:
    """The TFRecord masked CRC32C of ``data``."""
    crc = google_crc32c.value(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


class CorruptRecord:
    """Yielded in place of a record whose data fails its CRC, with ``skip_corrupt=True``: its
    length header was intact, so reading goes on with the next record."""

    def __init__(self, index: int, reason: str):
        self.index = index
        self.reason = reason


def read_records(
    path: str,
    start: int = 0,
    stop: int | None = None,
    *,
    verify: bool = True,
    skip_corrupt: bool = False,
) -> Iterator[bytes]:
    """Yield records ``start:stop`` of a TFRecord file (0-based). Records before ``start`` are
    skipped by their length headers (their data CRC is not checked).

    Raises CorruptRecordError naming the record index on a CRC mismatch or a truncated file;
    with ``skip_corrupt``, a record whose data alone is corrupt is yielded as ``CorruptRecord``
    instead (a bad length header or a truncation still raises: nothing after it can be found)."""
    with files.open_read(path) as f:
        size = files.size(path)
        index = 0
        while stop is None or index < stop:
            header = f.read(12)
            if not header:
                return
            if len(header) < 12:
                raise CorruptRecordError(
                    path, index, "file ends inside a record header (truncated shard)"
                )
            (length,) = struct.unpack("<Q", header[:8])
            (length_crc,) = struct.unpack("<I", header[8:])
            if verify and masked_crc(header[:8]) != length_crc:
                raise CorruptRecordError(path, index, "length CRC mismatch (corrupt shard)")
            if index < start:
                f.seek(length + 4, os.SEEK_CUR)
                if f.tell() > size:
                    raise CorruptRecordError(
                        path, index, "file ends inside a record (truncated shard)"
                    )
                index += 1
                continue
            data = f.read(length)
            footer = f.read(4)
            if len(data) < length or len(footer) < 4:
                raise CorruptRecordError(path, index, "file ends inside a record (truncated shard)")
            if verify and masked_crc(data) != struct.unpack("<I", footer)[0]:
                if not skip_corrupt:
                    raise CorruptRecordError(path, index, "data CRC mismatch (corrupt record)")
                yield CorruptRecord(index, "data CRC mismatch (corrupt record)")
                index += 1
                continue
            yield data
            index += 1


def count_records(path: str) -> int:
    """Number of records in a TFRecord file (reads headers only; no CRC check)."""
    n, pos = 0, 0
    size = files.size(path)
    with files.open_read(path) as f:
        while pos < size:
            f.seek(pos)
            (length,) = struct.unpack("<Q", f.read(8))
            pos += 16 + length
            n += 1
    return n


def encode_record(data: bytes) -> bytes:
    """One record in TFRecord framing."""
    length = struct.pack("<Q", len(data))
    return b"".join(
        [length, struct.pack("<I", masked_crc(length)), data, struct.pack("<I", masked_crc(data))]
    )


@dataclasses.dataclass(frozen=True)
class ShardFile:
    """A written shard: its size, sha256 and each record's (data offset, data length)."""

    num_bytes: int
    sha256: str
    offsets: list[tuple[int, int]]


def write_shard(path: str, records: Iterable[bytes]) -> ShardFile:
    """Write records to ``path`` all-or-nothing (``files.atomic_output``) as they come from the
    iterable (one at a time in memory), hashing and indexing them on the way, so nothing needs
    reading back (from an object store, say)."""
    digest = hashlib.sha256()
    offsets: list[tuple[int, int]] = []
    pos = 0
    with files.atomic_output(path) as f:
        for record in records:
            length = struct.pack("<Q", len(record))
            # framed piece by piece: a record is never copied into a framed one
            for part in (length, struct.pack("<I", masked_crc(length)), record):
                f.write(part)
                digest.update(part)
            footer = struct.pack("<I", masked_crc(record))
            f.write(footer)
            digest.update(footer)
            offsets.append((pos + 12, len(record)))
            pos += 16 + len(record)
    return ShardFile(pos, digest.hexdigest(), offsets)


COPY_CHUNK = 1 << 20


def concatenate(path: str, parts: Iterable[tuple[str, list]]) -> ShardFile:
    """Write the TFRecord files ``parts`` ((path, their (data offset, length) records), in
    order) one after the other to ``path``, all-or-nothing, copied in COPY_CHUNK pieces; out:
    the whole file's size, sha256 and record offsets (the parts' shifted), as ``write_shard``
    would give for their records. A part shorter than its records is refused (OSError)."""
    digest = hashlib.sha256()
    offsets: list[tuple[int, int]] = []
    pos = 0
    with files.atomic_output(path) as out:
        for part, records in parts:
            size = sum(16 + int(n) for _, n in records)
            copied = 0
            with files.open_read(part) as f:
                while chunk := f.read(min(COPY_CHUNK, size - copied)):
                    out.write(chunk)
                    digest.update(chunk)
                    copied += len(chunk)
            if copied != size:
                raise OSError(f"{part} holds {copied} bytes, not the {size} of its records")
            offsets.extend((pos + int(o), int(n)) for o, n in records)
            pos += size
    return ShardFile(pos, digest.hexdigest(), offsets)


def write_records_atomically(path: str, records: Iterable[bytes]) -> int:
    """Write records to ``path`` through a temporary file, fsync and rename; return the size.

    A crash (or a full disk) leaves no file under ``path``; the temporary file is removed."""
    return write_shard(path, records).num_bytes


def record_offsets(path: str) -> list[tuple[int, int]]:
    """(data offset, data length) of every record, from the headers alone (for random access)."""
    out, pos = [], 0
    size = files.size(path)
    with files.open_read(path) as f:
        while pos < size:
            f.seek(pos)
            header = f.read(12)
            if len(header) < 12:
                raise CorruptRecordError(
                    path, len(out), "file ends inside a record header (truncated shard)"
                )
            (length,) = struct.unpack("<Q", header[:8])
            if masked_crc(header[:8]) != struct.unpack("<I", header[8:])[0]:
                raise CorruptRecordError(path, len(out), "length CRC mismatch (corrupt shard)")
            if pos + 16 + length > size:
                raise CorruptRecordError(
                    path, len(out), "file ends inside a record (truncated shard)"
                )
            out.append((pos + 12, length))
            pos += 16 + length
    return out


def read_record_at(f, offset: int, length: int, *, path: str = "?", index: int = -1) -> bytes:
    """One record's data from an open file at a known offset, CRC-checked."""
    f.seek(offset)
    return check_record(f.read(length + 4), length, path=path, index=index)


def read_record_range(path: str, offset: int, length: int, *, index: int = -1) -> bytes:
    """One record's data by a single ranged read of its bytes and CRC (``offset``, ``length``
    from ``record_offsets`` or a record index), CRC-checked: the stream's random access, which
    stays one request per episode on an object store."""
    return check_record(files.read_range(path, offset, length + 4), length, path=path, index=index)


def check_record(data: bytes, length: int, *, path: str = "?", index: int = -1) -> bytes:
    """A record's ``length`` data bytes followed by its 4-byte masked CRC -> the data, checked."""
    if len(data) < length + 4:
        raise CorruptRecordError(path, index, "file ends inside a record (truncated shard)")
    if masked_crc(data[:length]) != struct.unpack("<I", data[length:])[0]:
        raise CorruptRecordError(path, index, "data CRC mismatch (corrupt record)")
    return data[:length]
