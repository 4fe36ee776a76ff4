"""Sequential reads of an object at cloud latency: ``BlockReader``, the file object
``files.open_read`` gives for a URL.

An object is read in blocks of ``BLOCK_BYTES``, each one ranged request (``fetch``, which
``files.open_read`` makes ``files.read_range``: retried on transient faults, a persistent one
a ``StorageError`` naming the object). While a
reader goes through an object in order, the next ``BLOCKS_AHEAD`` blocks are fetched
concurrently ahead of it, so a scan of a large shard waits out one request's latency, not one
per block. A seek elsewhere (reading record headers across large records) fetches only the
block it lands in. Memory: at most ``BLOCKS_AHEAD + 1`` blocks per open reader (40 MiB).
Local files never come here.
"""

from __future__ import annotations

import concurrent.futures
import io
from collections.abc import Callable

BLOCK_BYTES = 8 << 20
BLOCKS_AHEAD = 4


class BlockReader(io.RawIOBase):
    """A read-only, seekable binary file over an object of ``size`` bytes whose byte range
    ``[start, start + length)`` ``fetch(start, length)`` returns."""

    def __init__(
        self,
        fetch: Callable[[int, int], bytes],
        size: int,
        block_bytes: int = BLOCK_BYTES,
        ahead: int = BLOCKS_AHEAD,
    ):
        super().__init__()
        self.fetch, self.size = fetch, int(size)
        self.block_bytes, self.ahead = max(1, int(block_bytes)), max(0, int(ahead))
        self.requests = 0  # ranged requests made
        self._pos = 0
        self._blocks: dict[int, concurrent.futures.Future] = {}
        self._last = -2  # the block read last (sequential when the next is this + 1)
        self._pool = concurrent.futures.ThreadPoolExecutor(
            max(1, self.ahead), thread_name_prefix="oxe-block"
        )

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._pos, io.SEEK_END: self.size}[whence]
        self._pos = max(0, base + int(offset))
        return self._pos

    def readinto(self, buffer) -> int:
        view = memoryview(buffer).cast("B")
        done = 0
        while done < len(view) and self._pos < self.size:
            b, off = divmod(self._pos, self.block_bytes)
            data = self._block(b)
            n = min(len(view) - done, len(data) - off)
            view[done : done + n] = data[off : off + n]
            done += n
            self._pos += n
        return done

    def read(self, size: int = -1) -> bytes:
        if size is None or size < 0:
            size = max(0, self.size - self._pos)
        buf = bytearray(min(size, max(0, self.size - self._pos)))
        n = self.readinto(buf)
        return bytes(buf[:n])

    def readall(self) -> bytes:
        return self.read(-1)

    def _block(self, b: int) -> bytes:
        """Block ``b``'s bytes; when read in order, the next blocks' requests start too."""
        if b == self._last and b in self._blocks:
            return self._blocks[b].result()
        sequential = b in (0, self._last + 1)
        want = range(b, b + 1 + (self.ahead if sequential else 0))
        for k in [k for k in self._blocks if k not in want and k != b]:
            self._blocks.pop(k).cancel()
        for k in want:
            if k * self.block_bytes < self.size and k not in self._blocks:
                self._blocks[k] = self._pool.submit(self._fetch, k)
        self._last = b
        return self._blocks[b].result()

    def _fetch(self, b: int) -> bytes:
        start = b * self.block_bytes
        self.requests += 1
        return self.fetch(start, min(self.block_bytes, self.size - start))

    def close(self) -> None:
        if not self.closed:
            for future in self._blocks.values():
                future.cancel()
            self._blocks.clear()
            self._pool.shutdown(wait=True, cancel_futures=True)
        super().close()
