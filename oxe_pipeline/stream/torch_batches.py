"""Batches as PyTorch tensors, without copies: numpy batches through ``torch.from_numpy``, and a
DataLoader worker's batch in one block of shared memory, so it crosses to the training process
as one file descriptor and is read there in place.

PyTorch is imported here and in ``torch_dataset`` only (``pip install oxe-pipeline[torch]``);
nothing else in the project imports these modules.
"""

from __future__ import annotations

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


def shared_batch(template: dict[str, np.ndarray]) -> tuple[torch.Tensor, list, dict]:
    """Arrays shaped as ``template`` (a batch from ``batches.allocate_batch``), zeroed, in one
    block of shared memory -> (the block, a uint8 tensor; its spec [(key, dtype, shape,
    offset)]; the batch with numeric arrays as numpy views of the block, object arrays as they
    are)."""
    spec, offset = [], 0
    for key, value in template.items():
        if value.dtype == object:
            continue
        spec.append((key, value.dtype.str, value.shape, offset))
        offset += -(-value.nbytes // ALIGN) * ALIGN
    block = torch.zeros(max(offset, 1), dtype=torch.uint8).share_memory_()
    views = dict(template)
    views.update(_views(block, spec))
    return block, spec, views


def _views(block: torch.Tensor, spec: list) -> dict[str, np.ndarray]:
    raw = block.numpy()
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


def unpack(item: dict) -> dict[str, np.ndarray]:
    """A worker's item (``pack``) -> the numpy batch, its arrays views of the shared block."""
    batch = _views(item["block"], item["spec"])
    for key, values in item["objects"].items():
        arr = np.empty(len(values), object)
        arr[:] = values
        batch[key] = arr
    return batch
