"""The LeRobot side of the LeRobot tests: LeRobot's own venv (.venv/lerobot, built once by
scripts/setup_lerobot_venv.sh, as `make setup` does) and what runs in it: LeRobot's dataset
reader (tests/lerobot_reader.py), its writer (tests/lerobot_writer.py) and lerobot-doctor.

LeRobot cannot share the project's venv (it pins torch<2.11 and numpy<2.3), so its code runs
in subprocesses; a test that needs it skips, saying why, when that venv cannot be built."""

from __future__ import annotations

import fcntl
import json
import os
import subprocess

import numpy as np
import pytest

from oxe_pipeline.core import paths

VENV = os.environ.get("OXE_LEROBOT_VENV") or os.path.join(paths.REPO_ROOT, ".venv", "lerobot")
PYTHON = os.path.join(VENV, "bin", "python")
HERE = os.path.dirname(os.path.abspath(__file__))
OFFLINE = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "SVT_LOG": "1"}


def lerobot_python() -> str:
    """The LeRobot venv's python, built on first use (under a lock: test workers share it);
    skips the test with the reason when it cannot be built."""
    stamp = os.path.join(VENV, ".installed")
    if os.path.exists(stamp):
        return PYTHON
    os.makedirs(os.path.dirname(VENV), exist_ok=True)
    with open(VENV + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not os.path.exists(stamp):
            script = os.path.join(paths.REPO_ROOT, "scripts", "setup_lerobot_venv.sh")
            run = subprocess.run(
                ["bash", script, "python3.11", VENV], capture_output=True, text=True
            )
            if run.returncode != 0:
                pytest.skip(f"LeRobot's venv could not be built: {run.stderr.strip()[-500:]}")
    return PYTHON


def read_with_lerobot(root: str, tmp: str) -> tuple[dict, dict[str, np.ndarray]]:
    """LeRobot's LeRobotDataset over ``root``: (metadata, arrays of every frame by feature)."""
    out = os.path.join(tmp, "lerobot_read.npz")
    run = subprocess.run(
        [lerobot_python(), os.path.join(HERE, "lerobot_reader.py"), root, out],
        capture_output=True,
        text=True,
        env=OFFLINE,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    with np.load(out) as data:
        arrays = {k.replace("|", "/"): data[k] for k in data.files if k != "__meta__"}
        meta = json.loads(str(data["__meta__"]))
    return meta, arrays


def doctor(root: str) -> dict:
    """lerobot-doctor's JSON report of the dataset at ``root``."""
    exe = os.path.join(VENV, "bin", "lerobot-doctor")
    lerobot_python()
    run = subprocess.run([exe, root, "--json"], capture_output=True, text=True, env=OFFLINE)
    assert run.returncode in (0, 1), run.stderr[-3000:]
    return json.loads(run.stdout)
