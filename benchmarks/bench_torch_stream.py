"""The stream through a PyTorch DataLoader (StreamLoader, 2 workers) against the numpy stream at
the same thread count (2 decode threads), on the standardized Bridge sample with Octo's
settings: samples/s and the peak memory of the whole process tree (the training process and
its workers), each configuration in its own process, rounds alternating."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time

BATCHES = 200
BUFFER = 1000
WORKERS = 2
ROUNDS = 3
SAMPLE_S = 0.02  # how often the tree's memory is read


def _tree(pid: int) -> list[int]:
    """pid and all its descendants (Linux /proc)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo.extend(int(c) for c in f.read().split())
        except OSError:
            continue
    return out


def _memory_mb(pid: int) -> tuple[float, float]:
    """(Rss, Pss) of one process in MB, from /proc/PID/smaps_rollup; (0, 0) once it is gone."""
    got = {}
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                key, _, rest = line.partition(":")
                if key in ("Rss", "Pss"):
                    got[key] = int(rest.split()[0]) / 1024
    except OSError:
        return 0.0, 0.0
    return got.get("Rss", 0.0), got.get("Pss", 0.0)


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of one process so far (/proc/PID/stat); 0 once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class TreeMemory:
    """Samples the memory of this process's tree every ``SAMPLE_S`` in a thread: the peak of the
    summed Pss (shared pages counted once, split among their users) and of the summed Rss
    (shared pages counted in every process that maps them: an upper bound); and the CPU
    seconds each process has used (``mark()`` starts the count)."""

    def __init__(self):
        self.peak_pss = self.peak_rss = 0.0
        self.peak_processes = 0
        self.cpu: dict[int, float] = {}  # pid -> CPU seconds last seen
        self.cpu_at_mark = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            pids = _tree(os.getpid())
            mem = [_memory_mb(p) for p in pids]
            self.peak_rss = max(self.peak_rss, sum(r for r, _ in mem))
            self.peak_pss = max(self.peak_pss, sum(p for _, p in mem))
            self.peak_processes = max(self.peak_processes, len(pids))
            for p in pids:
                self.cpu[p] = max(self.cpu.get(p, 0.0), _cpu_s(p))
            self._stop.wait(SAMPLE_S)

    def mark(self) -> None:
        self.cpu_at_mark = sum(max(self.cpu.get(p, 0.0), _cpu_s(p)) for p in _tree(os.getpid()))

    def stop(self, samples: int) -> dict:
        self._stop.set()
        self._thread.join()
        return {
            "cpu_ms_per_sample": 1e3 * (sum(self.cpu.values()) - self.cpu_at_mark) / samples,
            "peak_pss_mb": self.peak_pss,
            "peak_rss_mb": self.peak_rss,
            "processes": self.peak_processes,
        }


def _measure(args) -> dict:
    """One configuration in this process: the first batch, then ``args.batches`` timed."""
    if args.torch_imported:
        import torch  # a PyTorch trainer's process has it, whichever loader it uses

        torch.set_num_threads(1)
    from oxe_pipeline.stream import Stream, manifest

    m = manifest.load_manifest(args.manifest)
    memory = TreeMemory()
    t_open = time.perf_counter()
    if args.mode == "numpy":
        loader = Stream(m, shuffle_buffer=args.buffer, workers=args.workers)
    else:
        from oxe_pipeline.stream.torch_dataset import StreamLoader, TorchStream

        loader = StreamLoader(TorchStream(m, shuffle_buffer=args.buffer), num_workers=args.workers)
    next(loader)
    first = time.perf_counter() - t_open
    memory.mark()
    t0 = time.perf_counter()
    for _ in range(args.batches):
        next(loader)
    dt = time.perf_counter() - t0
    samples = args.batches * manifest.settings_of(m).batch_size
    cpu = memory.stop(samples)  # before close: the work measured, not the shutdown
    loader.close()
    return {"samples_per_s": samples / dt, "first_batch_s": first, **cpu}


def _run_worker(manifest: str, mode: str, torch_imported: bool) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.bench_torch_stream", manifest, "--mode", mode]
    cmd += ["--workers", str(WORKERS), "--buffer", str(BUFFER), "--batches", str(BATCHES)]
    cmd += ["--torch-imported"] if torch_imported else []
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run() -> list[str]:
    from benchmarks.bench_stream import bridge_manifest

    m, what = bridge_manifest()
    configs = {
        "numpy stream, 2 threads, torch imported": ("numpy", True),
        "numpy stream, 2 threads, no torch": ("numpy", False),
        "StreamLoader, 2 DataLoader workers": ("torch", True),
    }
    runs: dict[str, list[dict]] = {name: [] for name in configs}
    for _ in range(ROUNDS):
        for name, (mode, with_torch) in configs.items():
            runs[name].append(_run_worker(m, mode, with_torch))
    base, plain, ours = (runs[n] for n in configs)
    lines = [
        f"over {what}: primary 256x256, window 2, chunk 4, augmentation on, batch 8, "
        f"buffer {BUFFER}, {BATCHES} batches after the first; medians of {ROUNDS} rounds"
    ]
    for name, rs in runs.items():
        lines.append(
            f"  {name}: {_median(rs, 'samples_per_s'):.0f} samples/s, "
            f"{_median(rs, 'cpu_ms_per_sample'):.2f} CPU-ms/sample, peak tree memory "
            f"{_median(rs, 'peak_pss_mb'):.0f} MB Pss / {_median(rs, 'peak_rss_mb'):.0f} MB Rss "
            f"({max(r['processes'] for r in rs)} processes), first batch after "
            f"{_median(rs, 'first_batch_s'):.1f} s"
        )
    speed = [o["samples_per_s"] / b["samples_per_s"] for o, b in zip(ours, base, strict=True)]
    cpu = [b["cpu_ms_per_sample"] / o["cpu_ms_per_sample"] for o, b in zip(ours, base, strict=True)]
    lines.append(
        f"  DataLoader / numpy stream: {statistics.median(speed):.2f}x samples/s (per round "
        f"{min(speed):.2f}-{max(speed):.2f}x; target >= 0.9x); samples per CPU-second "
        f"{statistics.median(cpu):.2f}x (per round {min(cpu):.2f}-{max(cpu):.2f}x: the workers "
        f"cost more CPU, and use it outside the training process's GIL)"
    )
    for label, ref in (("torch imported in both", base), ("numpy stream without torch", plain)):
        pss = _median(ours, "peak_pss_mb") / _median(ref, "peak_pss_mb")
        rss = _median(ours, "peak_rss_mb") / _median(ref, "peak_rss_mb")
        lines.append(
            f"  peak memory of the tree, {label}: {pss:.2f}x Pss, {rss:.2f}x Rss (target <= 1.5x)"
        )
    return lines


def _median(rs: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rs)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("manifest")
    p.add_argument("--mode", choices=["numpy", "torch"], required=True)
    p.add_argument("--workers", type=int, default=WORKERS)
    p.add_argument("--buffer", type=int, default=BUFFER)
    p.add_argument("--batches", type=int, default=BATCHES)
    p.add_argument("--torch-imported", action="store_true")
    print(json.dumps(_measure(p.parse_args())))


if __name__ == "__main__":
    main()
