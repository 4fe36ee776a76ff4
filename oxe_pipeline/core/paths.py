"""Where optional reference material lives (never required: everything works without it)."""

from __future__ import annotations

import os

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def shared_dir() -> str | None:
    """The ``shared`` folder beside the checkout (or $OXE_SHARED_DIR), if it exists."""
    path = os.environ.get("OXE_SHARED_DIR") or os.path.join(REPO_ROOT, "..", "shared")
    return os.path.abspath(path) if os.path.isdir(path) else None


def real_bridge_sample() -> str | None:
    """The real BridgeData V2 RLDS sample (shared/data/bridge_dataset/1.0.0), if present."""
    base = shared_dir()
    if base is None:
        return None
    path = os.path.join(base, "data", "bridge_dataset", "1.0.0")
    return path if os.path.exists(os.path.join(path, "dataset_info.json")) else None
