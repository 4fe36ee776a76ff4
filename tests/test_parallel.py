"""Training over every device: 1 device and 2 (XLA's host-platform device count) give the same
losses, FSDP-style parameter sharding too, and two processes on 127.0.0.1 (jax.distributed, each
feeding half the batch) train together to the same losses."""

from __future__ import annotations

import json
import os
import subprocess
import sys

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
