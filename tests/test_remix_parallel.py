"""`oxe mix learn` over every device and process (octo_train/parallel.py's mesh, as `oxe train`):
1 device, 2 devices (XLA's host-platform device count) and 2 processes on 127.0.0.1 (each
feeding half of every batch) learn the same weights."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from oxe_cli import OXE
from storage_servers import free_port
from test_parallel import TIMEOUT_S, _env, together

# small and quick, with a step size large enough that the weights move well away from the
# initial ones in a few steps
LEARN = ["--model", "dummy", "--reference-steps", "12", "--proxy-steps", "12", "--batch-size"]
LEARN += ["8", "--image-size", "32", "--text-encoder", "hash", "--step-size", "2.0", "--json"]


@pytest.fixture(scope="module")
def learn_setup(mixed_data_dir, tmp_path_factory):
    """The mixture over the three converted datasets, and its weights learned on 1 device."""
    base = tmp_path_factory.mktemp("remix_parallel")
    mix = base / "mix.toml"
    mix.write_text(
        'name = "three"\nrules = ["require_eef_delta"]\n'
        + "".join(
            f'[[datasets]]\nname = "{n}"\n'
            for n in ("bridge_dataset", "taco_play", "fractal20220817_data")
        )
        + "[stream]\nshuffle_buffer = 200\n"
    )
    one = _learn(str(mix), mixed_data_dir, base / "one.toml", 1)
    return str(mix), mixed_data_dir, one


def _learn(mix: str, data_dir: str, out, devices: int) -> tuple[dict, dict]:
    cmd = [*OXE, "mix", "learn", mix, "--data-dir", data_dir, "--out", str(out), *LEARN]
    proc = subprocess.run(cmd, env=_env(devices), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out.with_suffix(".json")) as f:
        return json.loads(proc.stdout), json.load(f)


def _learned(summary: dict) -> np.ndarray:
    return np.array([d["learned"] for d in summary["datasets"]])


def test_one_and_two_devices_learn_the_same_weights(learn_setup, tmp_path):
    mix, data_dir, (one, one_side) = learn_setup
    two, two_side = _learn(mix, data_dir, tmp_path / "two.toml", 2)
    assert (one["devices"], two["devices"]) == (1, 2)
    assert two_side["parallel"]["per_device_batch"] == 4  # the batch of 8 split over both
    assert one["image_sizes"] == {"primary": [32, 32], "wrist": [32, 32]}  # 64x64 stored
    history = np.array(one_side["history"])
    assert np.abs(history - one_side["initial"]).max() > 0.01  # the weights did move
    assert np.abs(history - np.array(two_side["history"])).max() < 1e-3
    assert np.abs(_learned(one) - _learned(two)).max() < 1e-3
    assert np.allclose(one_side["reference_loss"], two_side["reference_loss"], rtol=1e-3)


def test_two_processes_learn_the_same_weights(learn_setup, tmp_path):
    mix, data_dir, (one, _) = learn_setup
    out = tmp_path / "shared.toml"
    run = [*OXE, "mix", "learn", mix, "--data-dir", data_dir, "--out", str(out), *LEARN]
    run += ["--coordinator", f"127.0.0.1:{free_port()}", "--num-processes", "2"]
    outs = together([[*run, "--process-id", str(i)] for i in range(2)], _env(1))
    assert len(outs) == 2 and all(code == 0 for code, _, _ in outs), outs[-1][2][-3000:]
    # gloo (XLA's CPU collectives) prints a line of its own on stdout before the JSON
    first, second = (json.loads(stdout[stdout.index("{") :]) for _, stdout, _ in outs)
    assert (first["processes"], first["devices"]) == (2, 2)
    # every process computed the very same update; only process 0 showed progress
    assert first["datasets"] == second["datasets"]
    assert "mix learn: proxy" in outs[0][2] and "mix learn: proxy" not in outs[1][2]
    assert np.abs(_learned(first) - _learned(one)).max() < 1e-3
    with open(out.with_suffix(".json")) as f:
        assert json.load(f)["parallel"]["processes"] == 2  # written once, by process 0
