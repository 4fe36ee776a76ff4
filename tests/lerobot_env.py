"""The LeRobot side of the LeRobot tests: LeRobot's own venv (.venv/lerobot, built once by
scripts/setup_lerobot_venv.sh, as `make setup` does) and what runs in it: LeRobot's dataset
reader (tests/lerobot_reader.py), its writer (tests/lerobot_writer.py) and lerobot-doctor.
The writer makes v3.0 with the venv's lerobot 0.4.4, v2.1 with lerobot 0.3.3 (and datasets 3.6.0)
from .venv/lerobot/lerobot03, put first on PYTHONPATH over the same venv.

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
WRITER_V21 = os.path.join(VENV, "lerobot03")  # lerobot 0.3.3: its writer makes v2.1
HERE = os.path.dirname(os.path.abspath(__file__))
OFFLINE = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "SVT_LOG": "1"}


def _build_once(stamp: str, what: str, *args: str) -> None:
    """Run scripts/setup_lerobot_venv.sh with ``args`` unless ``stamp`` exists (under a lock: test
    workers share the venv); skips the test, saying why, when it fails."""
    if os.path.exists(stamp):
        return
    os.makedirs(os.path.dirname(VENV), exist_ok=True)
    with open(VENV + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not os.path.exists(stamp):
            script = os.path.join(paths.REPO_ROOT, "scripts", "setup_lerobot_venv.sh")
            run = subprocess.run(["bash", script, *args], capture_output=True, text=True)
            if run.returncode != 0 or not os.path.exists(stamp):
                said = (run.stderr.strip() or run.stdout.strip())[-500:]
                pytest.skip(f"{what} could not be set up (setup exit {run.returncode}): {said}")


def lerobot_python() -> str:
    """The LeRobot venv's python, built on first use; skips the test with the reason when it
    cannot be built."""
    _build_once(os.path.join(VENV, ".installed"), "LeRobot's venv", "python3.11", VENV)
    return PYTHON


def write_with_lerobot(
    root: str, tmp: str, version: str, episodes: int = 3, frames: int = 10, size: int = 64
) -> dict[str, np.ndarray]:
    """LeRobot's own writer (tests/lerobot_writer.py) makes a dataset of ``version`` ("v3.0":
    lerobot 0.4.4, "v2.1": lerobot 0.3.3) at ``root``; out: what it was given, by feature, over
    every frame (action [N, 7], observation.state [N, 8], task, cameras uint8 [N, H, W, 3])."""
    env = dict(OFFLINE)
    python = lerobot_python()
    if version == "v2.1":
        stamp = os.path.join(WRITER_V21, ".installed")
        _build_once(stamp, "LeRobot 0.3.3 (the v2.1 writer)", "python3.11", VENV, "v21-writer")
        env["PYTHONPATH"] = WRITER_V21
    out = os.path.join(tmp, "written.npz")
    script = os.path.join(HERE, "lerobot_writer.py")
    args = [python, script, root, out, str(episodes), str(frames), str(size)]
    run = subprocess.run(args, capture_output=True, text=True, env=env, cwd=tmp)
    assert run.returncode == 0, run.stderr[-3000:]
    with open(os.path.join(root, "meta", "info.json")) as f:
        assert json.load(f)["codebase_version"] == version, f"{root} is not LeRobot {version}"
    with np.load(out) as data:
        return {k: data[k] for k in data.files}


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
