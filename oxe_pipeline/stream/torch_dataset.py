"""The training stream for PyTorch: a ``torch.utils.data.IterableDataset`` (``TorchStream``) and
the DataLoader around it (``StreamLoader``), with the numpy stream's batches for any number of
workers and processes, and an exact, cheap resume (``state_dict`` / ``load_state_dict``, the
convention of torchdata's StatefulDataLoader).

How the work divides (one training process; a DDP run has one per rank)::

    training process: BatchPlan (interleave, shuffle buffer: once)  --frames of batch k-->
        DataLoader worker k mod N: decode + augment batch k into one shared-memory block
    --> DataLoader (in order: its round-robin over the workers is the batch order)
    --> StreamLoader: the block read in place as tensors; the plan marks batch k consumed

The cheap stages run once, in the training process (as in the numpy stream), so the shuffle
buffer is held once and the workers only decode: batch k is the numpy stream's batch k for
every N, and the state of the last batch handed out is the plan's, exact at any moment. With
``num_workers=0`` the numpy ``Stream`` runs in the process, with its decode threads.

DDP: each rank decodes only its rows of every global batch (``rank``/``world_size`` from
``torch.distributed`` when it is initialized, or given), as the JAX trainer's processes do.
"""

from __future__ import annotations

import collections
import functools
import multiprocessing
import queue
import threading
from typing import Any

import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stream import octo_layout, torch_batches
from oxe_pipeline.stream.batches import allocate_batch, materialize
from oxe_pipeline.stream.manifest import load_manifest, settings_of
from oxe_pipeline.stream.plan import BatchPlan
from oxe_pipeline.stream.training_stream import Stream, check_layout

POLL_S = 0.1  # how often a blocked feed or worker looks at the stop flag


def rank_rows(batch_size: int, rank: int | None, world_size: int | None) -> tuple[int, int]:
    """This rank's rows (start, stop) of a global batch of ``batch_size``: rank and world size
    given, else torch.distributed's when it is initialized, else the whole batch."""
    if rank is None or world_size is None:
        dist = torch.distributed
        ready = dist.is_available() and dist.is_initialized()
        rank = dist.get_rank() if ready else 0 if rank is None else rank
        world_size = dist.get_world_size() if ready else 1 if world_size is None else world_size
    if world_size < 1 or not 0 <= rank < world_size:
        raise OxeError(f"torch stream: rank {rank} is not one of a world of {world_size}")
    if batch_size % world_size:
        raise OxeError(
            f"torch stream: the global batch of {batch_size} does not divide over "
            f"{world_size} processes (set batch_size to a multiple of {world_size})"
        )
    per = batch_size // world_size
    return rank * per, (rank + 1) * per


class TorchStream(IterableDataset):
    """The training stream of a manifest (path or dict from ``oxe mix build``) as an endless
    IterableDataset of batches of tensors.

    layout: "stream" (flat keys: ``observation/image_primary`` uint8 [B, W, h, w, 3], ...,
    text as lists of str) or "octo" (Octo's nested batch, text as bytes; ``octo_layout``);
    channels_first: images as [..., 3, h, w] views; role, rank, world_size, resume (a
    ``state_dict()``) and stream setting overrides (batch_size is the global batch) as for
    ``Stream``. Iterated in the training process (``num_workers=0``), it runs the numpy stream
    with its threads; with workers use ``StreamLoader``."""

    def __init__(
        self,
        manifest: str | dict[str, Any],
        *,
        role: str = "train",
        layout: str = "stream",
        channels_first: bool = False,
        rank: int | None = None,
        world_size: int | None = None,
        resume: dict[str, Any] | None = None,
        **overrides,
    ):
        super().__init__()
        self.manifest = load_manifest(manifest) if isinstance(manifest, str) else manifest
        self.settings = settings_of(self.manifest, **overrides)
        self.overrides = overrides
        self.role = role
        self.layout = check_layout(layout, self.settings)
        self.channels_first = channels_first
        self.rows = rank_rows(self.settings.batch_size, rank, world_size)
        self.resume = resume
        self.feed: tuple | None = None  # set by StreamLoader for its workers
        self._stream: Stream | None = None

    def __iter__(self):
        if get_worker_info() is not None:
            return self._decode_feed()
        return self._in_process()

    def _in_process(self):
        self.close()
        stream = Stream(
            self.manifest,
            role=self.role,
            resume=self.resume,
            rows=self.rows,
            layout=self.layout,
            **self.overrides,
        )
        self._stream = stream
        try:
            for batch in stream:
                yield torch_batches.to_torch(batch, self.channels_first)
        finally:
            stream.close()

    def _decode_feed(self):
        """In a DataLoader worker: decode the batches the training process feeds it."""
        info = get_worker_info()
        if self.feed is None or len(self.feed[0]) != info.num_workers:
            raise OxeError(
                f"TorchStream in a DataLoader with {info.num_workers} workers: its workers are "
                "fed by the training process, so build the loader with StreamLoader(dataset, "
                "num_workers=N) (a plain DataLoader takes it with num_workers=0 only)"
            )
        feeds, stop_flag = self.feed
        s, m = self.settings, self.manifest
        names = [d["name"] for d in m["datasets"]]
        start, stop = self.rows
        template = allocate_batch(
            s, stop - start, m["action_dim"], m["proprio_dim"], s.action_horizon
        )
        pool = torch_batches.BlockPool(template)
        while (item := _get(feeds[info.id], stop_flag)) is not None:
            k, rows, released = item
            pool.release(released)
            block_id, block, batch = pool.take()
            for b, (frame, draws) in enumerate(rows):
                materialize(frame, draws, b, batch, s, names)
            yield torch_batches.pack(
                batch, block, pool.spec, k=k, block_id=block_id, made=pool.made
            )

    def state_dict(self) -> dict[str, Any]:
        """The stream's state as of the last batch this dataset yielded in the training process
        (JSON; ``Stream.state``); before any, the state it starts from."""
        if self._stream is not None:
            return self._stream.state()
        return self.resume if self.resume is not None else fresh_state(self)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state`` (from ``state_dict``) at the next iteration."""
        self.close()
        self.resume = state

    def close(self) -> None:
        if self._stream is not None:
            self.resume = self._stream.state()
            self._stream.close()
            self._stream = None


def fresh_state(ds: TorchStream) -> dict[str, Any]:
    """The state of a stream that has handed out nothing (resumes as a fresh start)."""
    s = ds.settings
    return {"role": ds.role, "samples": 0, "seed": s.seed, "batch_size": s.batch_size}


def _as_is(item):
    return item  # a worker's item is already its batch: nothing to convert


def _get(feed, stop):
    """The next item of a worker's feed, or None once the loader stops."""
    while not stop.is_set():
        try:
            return feed.get(timeout=POLL_S)
        except queue.Empty:
            continue
    return None


def _put(feed, item, stop) -> bool:
    while not stop.is_set():
        try:
            feed.put(item, timeout=POLL_S)
            return True
        except queue.Full:
            continue
    return False


class StreamLoader:
    """The DataLoader of a ``TorchStream``: ``num_workers`` DataLoader workers decode whole
    batches (batch k in worker k mod N, fed by the plan in this process), so the batches are the
    numpy stream's for any N; ``state_dict()`` is exact as of the last batch handed out, and
    ``load_state_dict(state)`` resumes there at about the cost of a fresh start.

    prefetch_factor, pin_memory, multiprocessing_context: as DataLoader's (prefetch_factor:
    decoded batches each worker keeps ready; each also has the frames of its next batch). A
    new iteration continues where the last stopped (the stream is endless)."""

    def __init__(
        self,
        dataset: TorchStream,
        num_workers: int = 0,
        *,
        prefetch_factor: int = 2,
        pin_memory: bool = False,
        multiprocessing_context: str | None = None,
    ):
        if not isinstance(dataset, TorchStream):
            raise OxeError(f"StreamLoader takes a TorchStream, not {type(dataset).__name__}")
        if num_workers < 0 or prefetch_factor < 1:
            raise OxeError(
                f"StreamLoader: num_workers {num_workers} and prefetch_factor "
                f"{prefetch_factor} must be >= 0 and >= 1"
            )
        self.dataset = dataset
        self.num_workers = int(num_workers)
        self.prefetch_factor = int(prefetch_factor)
        self.pin_memory = pin_memory
        self.multiprocessing_context = multiprocessing_context
        self._run: _InProcessRun | _FedRun | None = None

    def __iter__(self):
        if self._run is None:
            self._run = _FedRun(self) if self.num_workers else _InProcessRun(self)
        return self

    def __next__(self) -> dict[str, Any]:
        return iter(self)._run.next()

    @property
    def shared_blocks(self) -> int:
        """Shared-memory blocks the workers have allocated in this iteration (one per batch
        in flight or held by the trainer; the rest are reused)."""
        return sum(self._run.blocks_made) if isinstance(self._run, _FedRun) else 0

    def state_dict(self) -> dict[str, Any]:
        """The stream's state as of the last batch handed out (JSON)."""
        return self._run.state() if self._run is not None else self.dataset.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from ``state`` (from ``state_dict``) at the next batch."""
        self.close()
        self.dataset.load_state_dict(state)

    def close(self) -> None:
        """Stop the workers and the plan; a later iteration continues from here."""
        run, self._run = self._run, None
        if run is not None:
            self.dataset.resume = run.state()
            run.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()  # the feed thread and the workers outlive a loader nobody closed
        except Exception:  # the interpreter may be shutting down
            pass


class _InProcessRun:
    """num_workers=0: the numpy stream in this process, through a plain DataLoader."""

    def __init__(self, loader: StreamLoader):
        self.ds = loader.dataset
        self.it = iter(DataLoader(self.ds, batch_size=None, pin_memory=loader.pin_memory))

    def next(self) -> dict[str, Any]:
        return next(self.it)

    def state(self) -> dict[str, Any]:
        return self.ds.state_dict()

    def close(self) -> None:
        self.ds.close()


class _FedRun:
    """num_workers=N: the plan here feeds batch k to worker k mod N through its queue; the
    DataLoader hands the decoded batches back in order."""

    def __init__(self, loader: StreamLoader):
        ds = self.ds = loader.dataset
        n = loader.num_workers
        ctx = multiprocessing.get_context(loader.multiprocessing_context)
        self.stop = ctx.Event()
        self.feeds = [ctx.Queue(maxsize=1) for _ in range(n)]  # the next batch of each worker
        ds.feed = (self.feeds, self.stop)
        try:  # the workers start here, before the plan holds any memory
            self.it = iter(
                DataLoader(
                    ds,
                    batch_size=None,
                    num_workers=n,
                    prefetch_factor=loader.prefetch_factor,
                    pin_memory=loader.pin_memory,
                    multiprocessing_context=ctx,
                    collate_fn=_as_is,
                )
            )
        finally:
            ds.feed = None
        keep = octo_layout.row_info if ds.layout == "octo" else None
        try:
            self.plan = BatchPlan(
                ds.manifest, ds.settings, ds.role, resume=ds.resume, rows=ds.rows, keep=keep
            )
        except BaseException:
            self._stop_workers()
            raise
        self.error: BaseException | None = None
        self.k = 0  # the next batch due
        # per worker, the blocks whose batches this process has let go of (appended by their
        # finalizers, atomically; sent to the worker with its next batch to decode)
        self.released: list[collections.deque] = [collections.deque() for _ in range(n)]
        self.blocks_made = [0] * n  # shared blocks each worker has allocated so far
        self.thread = threading.Thread(target=self._feed, daemon=True, name="oxe-torch-feed")
        self.thread.start()

    def _feed(self) -> None:
        k, n = 0, len(self.feeds)
        try:
            while True:
                rows = self.plan.draw()
                released = self.released[k % n]
                done = [released.popleft() for _ in range(len(released))]
                if not _put(self.feeds[k % n], (k, rows, done), self.stop):
                    return
                k += 1
        except BaseException as exc:  # the workers stop; next() raises it
            self.error = exc
            for feed in self.feeds:
                _put(feed, None, self.stop)

    def next(self) -> dict[str, Any]:
        try:
            item = next(self.it)
        except StopIteration:
            err = self.error or OxeError("torch stream: the DataLoader's workers stopped")
            raise err from None
        if item["k"] != self.k:
            raise OxeError(f"torch stream: batch {item['k']} came where batch {self.k} was due")
        released = self.released[self.k % len(self.feeds)]
        self.blocks_made[self.k % len(self.feeds)] = item["made"]
        self.k += 1
        kept = self.plan.consumed()
        # the worker may reuse the block once every tensor of this batch is gone
        batch = torch_batches.unpack(item, functools.partial(released.append, item["block_id"]))
        if self.ds.layout == "octo":
            batch = octo_layout.to_octo(batch, kept, self.ds.settings)
        return torch_batches.to_torch(batch, self.ds.channels_first)

    def state(self) -> dict[str, Any]:
        return self.plan.state()

    def _stop_workers(self) -> None:
        self.stop.set()
        shutdown = getattr(self.it, "_shutdown_workers", None)  # else when it is collected
        if shutdown is not None:
            shutdown()
        for feed in self.feeds:
            feed.cancel_join_thread()  # what is left in a feed is dropped
            feed.close()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=10)
        self._stop_workers()
        self.plan.close()
