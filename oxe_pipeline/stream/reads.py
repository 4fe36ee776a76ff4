"""Episode reads ahead of need, for datasets in object stores.

The stream knows each dataset's episode order for the rest of the epoch (it is drawn from a
seeded generator before the epoch starts), so ``EpisodeReads`` starts the next episodes' ranged
reads (one request each) on a shared pool of I/O threads while the producer turns the current
episode into frames. What the producer gets is the same parsed episode a plain read gives, so
the batches do not depend on latency or on the order in which reads complete.

Bounds, per dataset: at most ``reads_in_flight`` reads at once (the episode wanted now
included) and as many episodes held ahead, and no new read is started while those held ahead
reach ``read_ahead_mb`` MiB of records (one is always allowed, so an episode larger than the
bound is still read). The memory a stream
holds for reads ahead is at most, per dataset, ``read_ahead_mb`` plus one episode's record, and
the parsed episodes of those records (parsing makes views of the record's bytes, no copies of
images).

Local datasets are read when needed (a seek in an open file costs microseconds): nothing is
read ahead, and nothing changes on local disk.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import threading
import time
from typing import Any

MAX_IO_THREADS = 64  # threads a stream's reads ahead use at most, all its datasets together


@dataclasses.dataclass
class ReadStats:
    """What one dataset's reads cost: episodes read, their bytes, the seconds the reads took
    (summed over reads, so concurrent reads overlap) and the seconds the producer waited."""

    episodes: int = 0
    bytes: int = 0
    read_s: float = 0.0
    wait_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        mean = self.read_s / self.episodes if self.episodes else float("nan")
        return {
            "episodes": self.episodes,
            "bytes": self.bytes,
            "mean_read_ms": 1000 * mean,
            "wait_s": self.wait_s,
        }


def io_pool(datasets: int, reads_in_flight: int) -> concurrent.futures.ThreadPoolExecutor:
    """The I/O threads of a stream's reads ahead: enough for every dataset's reads in flight,
    at most MAX_IO_THREADS."""
    n = max(1, min(MAX_IO_THREADS, datasets * max(1, reads_in_flight)))
    return concurrent.futures.ThreadPoolExecutor(n, thread_name_prefix="oxe-read")


class EpisodeReads:
    """Reads ahead of one dataset's episodes (see the module's docstring).

    read: episode index -> parsed episode (the EpisodeIndex's ``read``); length: episode index
    -> its record's bytes; remote: whether the dataset is in an object store (only then is
    anything read ahead, ``files.is_url``); pool: the stream's I/O threads."""

    def __init__(
        self,
        read,
        length,
        remote: bool,
        pool: concurrent.futures.Executor | None,
        reads_in_flight: int,
        read_ahead_mb: float,
    ):
        self._read, self._length = read, length
        self.ahead_enabled = bool(remote and pool is not None and reads_in_flight > 0)
        self._pool = pool
        self.limit = max(0, int(reads_in_flight))
        self.max_bytes = int(read_ahead_mb * (1 << 20))
        self._pending: collections.OrderedDict[int, concurrent.futures.Future] = (
            collections.OrderedDict()
        )
        self._held_bytes = 0
        self.stats = ReadStats()
        self._lock = threading.Lock()

    def get(self, episode: int, upcoming=()) -> dict[str, Any]:
        """Episode ``episode``, parsed: from a read started earlier, else read now. upcoming:
        the episodes needed next, in order; reads of the first of them start before this
        returns (within the bounds)."""
        future = self._pending.pop(episode, None)
        if future is not None:
            self._held_bytes -= self._length(episode)
        self._start(upcoming, busy=future is None or not future.done())
        t0 = time.perf_counter()
        if future is None:
            parsed = self._timed_read(episode)
        else:
            parsed = future.result()
        with self._lock:
            self.stats.wait_s += time.perf_counter() - t0
        return parsed

    def _start(self, upcoming, busy: bool) -> None:
        """Start reads of ``upcoming`` within the bounds (busy: the episode wanted now is still
        being read, and counts as one in flight)."""
        if not self.ahead_enabled:
            return
        for episode in upcoming:
            if len(self._pending) + busy >= self.limit:
                break
            if episode in self._pending:
                continue
            if self._pending and self._held_bytes >= self.max_bytes:
                break
            self._pending[episode] = self._pool.submit(self._timed_read, episode)
            self._held_bytes += self._length(episode)

    def _timed_read(self, episode: int) -> dict[str, Any]:
        t0 = time.perf_counter()
        parsed = self._read(episode)
        with self._lock:
            self.stats.episodes += 1
            self.stats.bytes += self._length(episode)
            self.stats.read_s += time.perf_counter() - t0
        return parsed

    def drop(self) -> None:
        """Forget the reads ahead (a restore changes the order): cancel what has not started."""
        for future in self._pending.values():
            future.cancel()
        self._pending.clear()
        self._held_bytes = 0
