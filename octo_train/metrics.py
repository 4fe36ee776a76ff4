"""A run's metrics: one JSON line per logged step in RUN_DIR/metrics.jsonl, mirrored to
TensorBoard when tensorboardX is installed."""

from __future__ import annotations

import json
import os
import sys
from typing import Any

from oxe_pipeline.core.files import write_bytes_atomically

METRICS_FILE = "metrics.jsonl"


def tensorboard_writer(run_dir: str):
    """A tensorboardX writer into RUN_DIR/tensorboard, None when tensorboardX is missing."""
    blocked = "torch" not in sys.modules
    if blocked:  # tensorboardX imports PyTorch (2-3 s) only to accept its tensors, if it can;
        sys.modules["torch"] = None  # the metrics are floats: its `import torch` fails here
    try:
        from tensorboardX import SummaryWriter  # lazily: an optional dependency
    except ImportError:
        return None
    finally:
        if blocked and sys.modules.get("torch", 0) is None:
            del sys.modules["torch"]  # a later `import torch` works as ever
    return SummaryWriter(os.path.join(run_dir, "tensorboard"))


def log_metrics(run_dir: str, writer, record: dict[str, Any]) -> None:
    """Append ``record`` ({"step": int, name: float, ...}) to metrics.jsonl, and its scalars to
    ``writer`` when there is one."""
    with open(os.path.join(run_dir, METRICS_FILE), "a") as f:
        f.write(json.dumps(record) + "\n")
    if writer is not None:
        for k, v in record.items():
            if k != "step":
                writer.add_scalar(k, v, record["step"])
        writer.flush()


def truncate_metrics(run_dir: str, step: int) -> None:
    """On resume, drop metrics logged after the checkpoint (they will be logged again)."""
    path = os.path.join(run_dir, METRICS_FILE)
    if not os.path.exists(path):
        return
    keep = []
    with open(path) as f:
        for line in f:
            try:
                if json.loads(line)["step"] <= step:
                    keep.append(line)
            except (ValueError, KeyError):  # a line cut off by a kill
                continue
    write_bytes_atomically(path, "".join(keep).encode())


def read_metrics(run_dir: str) -> list[dict[str, Any]]:
    """Every record of RUN_DIR/metrics.jsonl, in order ([] when there is none)."""
    path = os.path.join(run_dir, METRICS_FILE)
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]
