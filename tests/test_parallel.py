"""Training over every device: 1 device and 2 (XLA's host-platform device count) give the same
losses, FSDP-style parameter sharding too, and two processes on 127.0.0.1 (jax.distributed, each
feeding half the batch) train together to the same losses."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from oxe_cli import OXE
from storage_servers import free_port

WORKER = os.path.join(os.path.dirname(__file__), "parallel_worker.py")
TIMEOUT_S = 300


def _env(devices: int) -> dict[str, str]:
    flags = os.environ.get("XLA_FLAGS", "")
    return {**os.environ, "XLA_FLAGS": f"{flags} --xla_force_host_platform_device_count={devices}"}


def _run(devices: int, *args: str) -> dict:
    out = subprocess.run(
        [sys.executable, WORKER, *args],
        env=_env(devices),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _close(a: list[float], b: list[float], rel: float = 1e-3) -> bool:
    return all(abs(x - y) <= rel * abs(x) for x, y in zip(a, b, strict=True))


def test_one_and_two_devices_and_fsdp_give_the_same_losses():
    one = _run(1, "local")
    two = _run(2, "local")
    fsdp = _run(2, "local", "fsdp")
    assert one["devices"] == 1 and two["devices"] == 2 and fsdp["devices"] == 2
    assert one["losses"][-1] < one["losses"][0]  # it trains
    assert _close(one["losses"], two["losses"]) and _close(one["losses"], fsdp["losses"])


def test_two_processes_train_together():
    port = str(free_port())
    procs = [
        subprocess.Popen(
            [sys.executable, WORKER, "proc", str(i), "2", port],
            env=_env(1),
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        for i in range(2)
    ]
    outs = []
    for p in procs:
        stdout, _ = p.communicate(timeout=TIMEOUT_S)
        assert p.returncode == 0
        outs.append(json.loads(stdout.strip().splitlines()[-1]))
    assert outs[0]["devices"] == 2 and outs[0]["losses"] == outs[1]["losses"]
    assert _close(outs[0]["losses"], _run(1, "local")["losses"])


TRAIN = ["--config", "dummy", "--batch-size", "8", "--text-encoder", "hash", "--log-every", "1"]


def _train(manifest: str, out, steps: int, devices: int = 1, *extra: str) -> str:
    cmd = [*OXE, "train", manifest, "--out", str(out), "--steps", str(steps), *TRAIN, *extra]
    proc = subprocess.run(cmd, env=_env(devices), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _losses(run) -> list[float]:
    with open(os.path.join(run, "metrics.jsonl")) as f:
        return [json.loads(line)["loss"] for line in f]


def test_oxe_train_over_devices_and_processes_and_resume_elsewhere(mixed_manifest, tmp_path):
    """The same run (global batch 8) on 1 device, on 2, and on 2 processes gives the same
    losses; the 2-process checkpoint resumes in a 1-process run with the same next losses."""
    straight = tmp_path / "one_device"
    _train(mixed_manifest, straight, 6, 1)
    two = tmp_path / "two_devices"
    out = _train(mixed_manifest, two, 4, 2)
    assert "devices: 2 x cpu in 1 process(es)" in out and "4 per device" in out
    with open(two / "run.json") as f:
        assert json.load(f)["parallel"]["devices"] == 2
    assert _close(_losses(straight)[:4], _losses(two))

    shared = tmp_path / "two_processes"
    port = str(free_port())
    procs = [
        subprocess.Popen(
            [
                *OXE,
                "train",
                mixed_manifest,
                "--out",
                str(shared),
                "--steps",
                "4",
                *TRAIN,
                "--checkpoint-every",
                "4",
                "--coordinator",
                f"127.0.0.1:{port}",
                "--num-processes",
                "2",
                "--process-id",
                str(i),
            ],
            env=_env(1),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    for p in procs:
        stdout, stderr = p.communicate(timeout=TIMEOUT_S)
        assert p.returncode == 0, stderr
    assert "in 2 process(es)" in stdout
    assert _close(_losses(straight)[:4], _losses(shared))
    _train(
        mixed_manifest, shared, 6, 1, "--resume"
    )  # one process, one device, from their checkpoint
    assert _close(_losses(straight), _losses(shared))
