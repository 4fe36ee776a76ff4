"""Batches as PyTorch tensors, without copies: numpy batches through ``torch.from_numpy``, and a
DataLoader worker's batch in one block of shared memory, so it crosses to the training process
as one file descriptor and is read there in place.

PyTorch is imported here and in ``torch_dataset`` only (``pip install oxe-pipeline[torch]``);
nothing else in the project imports these modules.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np
import torch

ALIGN = 64  # bytes: every array of a shared batch starts on a cache line


def to_torch(batch: dict[str, Any], channels_first: bool = False) -> dict[str, Any]:
    """A numpy batch (flat or nested dicts) -> the same structure of tensors sharing its memory
    (``torch.from_numpy``); text (object arrays) -> lists of str or bytes.

    channels_first: images [..., h, w, 3] -> [..., 3, h, w] as a view (no copy; in memory it is
    PyTorch's channels_last format, which its convolutions take as it is)."""
    out: dict[str, Any] = {}
    for key, value in batch.items():
        if isinstance(value, dict):
            out[key] = to_torch(value, channels_first)
        elif value.dtype == object:
            out[key] = list(value)
        else:
            tensor = torch.from_numpy(value)
            if channels_first and _is_image(key, value):
                tensor = tensor.movedim(-1, -3)
            out[key] = tensor
    return out


def _is_image(key: str, value: np.ndarray) -> bool:
    name = key.rsplit("/", 1)[-1]
    return name.startswith("image_") and value.ndim >= 3 and value.shape[-1] == 3


def _layout(template: dict[str, np.ndarray]) -> tuple[list, int]:
    """The numeric arrays of a batch laid out in one block: (spec [(key, dtype, shape,
    offset)], bytes)."""
    spec, offset = [], 0
    for key, value in template.items():
        if value.dtype == object:
            continue
        spec.append((key, value.dtype.str, value.shape, offset))
        offset += -(-value.nbytes // ALIGN) * ALIGN
    return spec, max(offset, 1)


def _new_block(size: int) -> torch.Tensor:
    # a new shared storage, as DataLoader's own collate makes one in a worker (a tensor moved
    # to shared memory with share_memory_() keeps its first allocation in the worker); a new
    # shared file reads as zeros
    return torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(size))


class BlockPool:
    """A DataLoader worker's shared blocks for batches shaped as ``template`` (a batch from
    ``batches.allocate_batch``), one per batch in flight, reused once the training process has
    let go of every tensor of a block's batch (fresh shared memory costs a page fault per
    4 KiB, about a third of the decoding). ``keep``: free blocks kept at most."""

    def __init__(self, template: dict[str, np.ndarray], keep: int = 8):
        self.spec, self.size = _layout(template)
        self.text = {k: len(v) for k, v in template.items() if v.dtype == object}
        self.blocks: dict[int, torch.Tensor] = {}  # id -> block, in use or free
        self.free: list[int] = []
        self.keep = keep
        self.made = 0  # blocks allocated so far

    def release(self, ids: list[int]) -> None:
        """The training process no longer holds the blocks ``ids``."""
        self.free.extend(i for i in ids if i in self.blocks)
        while len(self.free) > self.keep:
            self.blocks.pop(self.free.pop(0))

    def take(self) -> tuple[int, torch.Tensor, dict]:
        """A zeroed block -> (its id, the block, a uint8 tensor; a batch shaped as the
        template: numeric arrays numpy views of the block, new object arrays for the text)."""
        if self.free:
            block_id = self.free.pop()
            self.blocks[block_id].numpy()[:] = 0
        else:
            block_id, self.made = self.made, self.made + 1
            self.blocks[block_id] = _new_block(self.size)
        block = self.blocks[block_id]
        batch = _views(block, self.spec)
        batch.update({k: np.empty(n, object) for k, n in self.text.items()})
        return block_id, block, batch


def _views(block: torch.Tensor | np.ndarray, spec: list) -> dict[str, np.ndarray]:
    raw = block.numpy() if isinstance(block, torch.Tensor) else block
    out = {}
    for key, dtype, shape, offset in spec:
        dt = np.dtype(dtype)
        n = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
        out[key] = raw[offset : offset + n].view(dt).reshape(shape)
    return out


def pack(batch: dict[str, np.ndarray], block: torch.Tensor, spec: list, **extra) -> dict:
    """A decoded batch whose numeric arrays live in ``block`` -> the item a worker yields:
    the block (sent as one descriptor), its spec, the text as lists, and ``extra``."""
    objects = {k: list(v) for k, v in batch.items() if v.dtype == object}
    return {"block": block, "spec": spec, "objects": objects, **extra}


def unpack(item: dict, on_release=None) -> dict[str, np.ndarray]:
    """A worker's item (``pack``) -> the numpy batch, its arrays views of the shared block;
    ``on_release()`` is called once nothing made from them (tensors included) is left."""
    raw = item["block"].numpy()  # every view, and every tensor made of one, holds this array
    if on_release is not None:
        weakref.finalize(raw, on_release)
    batch = _views(raw, item["spec"])
    for key, values in item["objects"].items():
        arr = np.empty(len(values), object)
        arr[:] = values
        batch[key] = arr
    return batch
