"""One rank of a two-process torch.distributed run (gloo on 127.0.0.1), run by
tests/test_torch_stream.py: the rank builds its TorchStream without saying its rank (it is read
from torch.distributed), decodes 3 batches with 2 DataLoader workers and writes them to a .npz.

    python torch_ddp_worker.py MANIFEST RANK WORLD PORT OUT.npz
"""

from __future__ import annotations

import sys

import numpy as np
import torch.distributed as dist

from oxe_pipeline.stream.torch_dataset import StreamLoader, TorchStream


def main(manifest: str, rank: int, world: int, port: int, out: str) -> None:
    dist.init_process_group(
        "gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world
    )
    try:
        with StreamLoader(TorchStream(manifest), num_workers=2) as loader:
            batches = [next(loader) for _ in range(3)]
        arrays = {}
        for k, batch in enumerate(batches):
            for key, value in batch.items():
                arrays[f"{k}|{key}"] = (
                    np.asarray(value) if isinstance(value, list) else value.numpy()
                )
        np.savez(out, **arrays)
        dist.barrier()
    finally:
        dist.destroy_process_group()


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5])
