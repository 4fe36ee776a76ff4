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
    # FSDP really splits the large parameters (each device holds half of each), plain data
    # parallelism none
    assert two["sharded_leaves"] == 0 and fsdp["sharded_leaves"] > 0
    assert fsdp["piece_fractions"] == [0.5] * fsdp["sharded_leaves"]
    assert one["losses"][-1] < one["losses"][0]  # it trains
    assert _close(one["losses"], two["losses"]) and _close(one["losses"], fsdp["losses"])


def together(cmds: list[list[str]], env: dict, timeout: float = TIMEOUT_S) -> list[tuple]:
    """Run the commands at once -> [(returncode, stdout, stderr)]. Waits for all within
    ``timeout``; whatever happens (a failure, a timeout), none is left running after."""
    procs = [
        subprocess.Popen(c, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for c in cmds
    ]
    try:
        outs = []
        for p in procs:
            stdout, stderr = p.communicate(timeout=timeout)
            outs.append((p.returncode, stdout, stderr))
            if p.returncode != 0:  # its partners would wait for it forever
                break
        return outs
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)


def test_a_failed_pair_leaves_no_process_behind():
    """One partner fails at once, the other would wait forever (as a process waits for its
    coordinator): together() returns the failure and leaves no process running."""
    import psutil

    before = {c.pid for c in psutil.Process().children(recursive=True)}
    cmds = [[sys.executable, "-c", "raise SystemExit(3)"]]
    cmds.append([sys.executable, "-c", "import time; time.sleep(120)"])
    outs = together(cmds, dict(os.environ), timeout=60)
    assert outs[0][0] == 3 and len(outs) == 1
    assert {c.pid for c in psutil.Process().children(recursive=True)} <= before


def test_two_processes_train_together():
    port = str(free_port())
    cmds = [[sys.executable, WORKER, "proc", str(i), "2", port] for i in range(2)]
    outs = []
    for code, stdout, stderr in together(cmds, _env(1)):
        assert code == 0, stderr[-3000:]
        outs.append(json.loads(stdout.strip().splitlines()[-1]))
    assert len(outs) == 2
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
    run = [*OXE, "train", mixed_manifest, "--out", str(shared), "--steps", "4", *TRAIN]
    run += ["--checkpoint-every", "4", "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    outs = together([[*run, "--process-id", str(i)] for i in range(2)], _env(1))
    assert len(outs) == 2 and all(code == 0 for code, _, _ in outs), outs[-1][2][-3000:]
    assert "in 2 process(es)" in outs[-1][1]
    assert _close(_losses(straight)[:4], _losses(shared))
    _train(
        mixed_manifest, shared, 6, 1, "--resume"
    )  # one process, one device, from their checkpoint
    assert _close(_losses(straight), _losses(shared))
