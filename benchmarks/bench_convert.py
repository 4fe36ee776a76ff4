"""Conversion: `oxe convert` of a generated fractal20220817_data sample (its real schema, 256x320
JPEG primary) per frame against an OpenCV floor from the same run, 2 workers against 1, and a
worker's peak RSS at two dataset sizes.

- floor: decode every source JPEG of the timed episodes, resize it to 256x256 (INTER_AREA) and
  encode it (quality 95) with OpenCV, one process, one thread, a plain loop.
- 1 worker: ``convert.convert`` with the default DirectRunner (in-process).
- 2 workers: Beam's DaskRunner on a local dask.distributed cluster of 2 single-threaded worker
  processes (dask's profiler off), started (and warmed by a small conversion) before the timed
  runs, as a standing cluster is; the launching process only waits.
- the machine's parallelism: the floor loop run in both workers at once (on the first PAIR
  episodes' frames), per frame against alone (on a shared machine, what 2 workers can get).
- these alternate for ROUNDS rounds in one session process (a slow spell of the shared machine
  hits all of them); figures are medians, with the per-round range. Then, once, the
  DirectRunner's own 2 worker processes, which each run starts (and pays for) afresh.
- RSS: each size converted in a fresh process as one unit (``episodes_per_shard`` = the size:
  the worst case, every record of the run through one worker); its VmHWM.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import time

from benchmarks.common import BENCH_DIR

NAME = "fractal20220817_data"
EPISODES = 800  # generated once into bench_out/ and reused
TIMED = 800  # episodes of each timed conversion (its first ones): the 17.5k frames
PAIR = 200  # episodes whose frames the machine's own 2-vs-1 is measured on
RSS_SIZES = (200, 800)
ROUNDS = 2
WARM = 72  # episodes of the warm-up conversions: a unit of several pieces, as the timed runs
SIZE = (256, 256)


def _source() -> str:
    from oxe_pipeline.synth import samples

    raw = os.path.join(BENCH_DIR, f"raw_{NAME}_{EPISODES}")
    done = os.path.join(raw, "complete")
    if not os.path.exists(done):
        shutil.rmtree(raw, ignore_errors=True)
        samples.generate_dataset(NAME, raw, episodes={"train": EPISODES})
        open(done, "w").close()
    version = next(d for d in os.listdir(os.path.join(raw, NAME)))
    return os.path.join(raw, NAME, version)


def _load() -> str:
    with open("/proc/loadavg") as f:
        return f.read().split()[0]


def _child(*args: str) -> list[dict]:
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.bench_convert", *args],
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONWARNINGS="ignore"),
    )
    if out.returncode != 0:
        raise RuntimeError(f"bench_convert {args[0]} failed:\n{out.stderr[-3000:]}")
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def run():
    t0 = time.time()
    src = _source()
    gen_s = time.time() - t0
    yield (
        f"  config: {NAME} sample, {EPISODES} generated episodes (256x320 JPEG primary; "
        f"generation {gen_s:.0f} s, cached in bench_out/); timed conversions: the first {TIMED} "
        f"episodes -> primary {SIZE[0]}x{SIZE[1]}, {ROUNDS} rounds; {os.cpu_count()} CPUs, "
        f"load average {_load()} at the start"
    )
    rows = _child("session", src)
    floors = [r for r in rows if r["what"] == "floor"]
    ones = [r for r in rows if r["what"] == "one"]
    twos = [r for r in rows if r["what"] == "two"]
    frames = floors[0]["frames"]
    floor_ms = statistics.median(r["seconds"] for r in floors) / frames * 1e3
    one_ms = statistics.median(r["seconds"] for r in ones) / frames * 1e3
    ratios = [o["seconds"] / f["seconds"] for o, f in zip(ones, floors, strict=True)]
    cpu = [o["cpu"] / f["cpu"] for o, f in zip(ones, floors, strict=True)]
    yield (
        f"  floor (OpenCV decode + INTER_AREA resize + encode, one thread): {floor_ms:.3f} ms per "
        f"frame ({frames} frames, median of {len(floors)})"
    )
    yield (
        f"  conversion per frame: {one_ms:.3f} ms = {one_ms / floor_ms:.2f}x the floor "
        f"(per round {min(ratios):.2f}-{max(ratios):.2f}x; CPU time {statistics.median(cpu):.2f}x "
        f"the floor's) (target <= 1.5x: {'met' if one_ms / floor_ms <= 1.5 else 'NOT met'})"
    )
    pairs = [r for r in rows if r["what"] == "pair"]
    # per frame: the pair ran the first PAIR episodes' frames, the floor all timed ones
    machine = [
        2 * (f["seconds"] / f["frames"]) / (p["seconds"] / p["frames"])
        for f, p in zip(floors, pairs, strict=True)
    ]
    speed = [o["seconds"] / t["seconds"] for o, t in zip(ones, twos, strict=True)]
    work = statistics.median(t["worker_cpu"] / o["cpu"] for o, t in zip(ones, twos, strict=True))
    s, m = statistics.median(speed), statistics.median(machine)
    yield (
        f"  2 workers (DaskRunner, local cluster of 2 processes) vs 1 (DirectRunner): {s:.2f}x "
        f"(per round {min(speed):.2f}-{max(speed):.2f}x; the workers' CPU {work:.2f}x the one "
        f"worker's; launcher CPU {statistics.median(t['cpu'] for t in twos):.2f} s a run) "
        f"(target >= 1.8x: {'met' if s >= 1.8 else 'NOT met'})"
    )
    inflation = statistics.median(
        (p["cpu"] / p["frames"]) / (2 * f["cpu"] / f["frames"])
        for f, p in zip(floors, pairs, strict=True)
    )
    yield (
        f"  the machine's own 2-vs-1: the floor loop in both workers at once did 2x the work "
        f"{m:.2f}x as fast as alone (per round {min(machine):.2f}-{max(machine):.2f}x; 2.0 on "
        f"2 free cores; its CPU time {inflation:.2f}x alone's) -> the conversion's parallel "
        f"efficiency {s / m:.0%}"
    )
    proc = next(r for r in rows if r["what"] == "processes")
    one_s = statistics.median(r["seconds"] for r in ones)
    yield (
        f"  for reference, the DirectRunner's 2 worker processes (--direct_running_mode="
        f"multi_processing --direct_num_workers=2, started by the run): {proc['seconds']:.1f} s, "
        f"{one_s / proc['seconds']:.2f}x the 1-worker median"
    )
    cli = {1: [], 2: []}
    for _ in range(ROUNDS):
        for n in cli:
            cli[n].append(_cli_seconds(src, n))
    one_cli, two_cli = (statistics.median(cli[n]) for n in (1, 2))
    yield (
        f"  `oxe convert --workers 2` against `--workers 1`, whole commands (interpreter start, "
        f"the local cluster's start, conversion): {two_cli:.1f} s against {one_cli:.1f} s -> "
        f"{one_cli / two_cli:.2f}x (target >= 1.7x: {'met' if one_cli / two_cli >= 1.7 else 'NOT met'})"
    )
    yield f"  (load average {_load()} after the timed rounds: others' work on a shared machine)"
    rss = {}
    for n in RSS_SIZES:
        t = time.perf_counter()
        rss[n] = {**_child("rss", src, str(n))[0], "process_s": time.perf_counter() - t}
    small, big = (rss[n] for n in RSS_SIZES)
    yield (
        f"  worker peak RSS (one unit, a fresh in-process DirectRunner run, VmHWM): "
        f"{RSS_SIZES[0]} episodes {small['peak_rss_mb']:.0f} MB, {RSS_SIZES[1]} episodes "
        f"{big['peak_rss_mb']:.0f} MB -> {big['peak_rss_mb'] / small['peak_rss_mb']:.2f}x "
        f"for {RSS_SIZES[1] // RSS_SIZES[0]}x the data (target flat, ~1.0x)"
    )
    yield (
        f"  the whole process of the {RSS_SIZES[1]}-episode run (interpreter start, imports, "
        f"conversion): {big['process_s']:.1f} s = {big['process_s'] / big['frames'] * 1e3:.3f} ms "
        f"per frame = {big['process_s'] / big['frames'] * 1e3 / floor_ms:.2f}x the floor"
    )


# ------------------------------------------------------------------- the measuring processes


def _cli_seconds(src: str, workers: int) -> float:
    """Wall seconds of the whole `oxe convert ... --workers N` command on the TIMED episodes."""
    out = os.path.join(BENCH_DIR, f"convert_cli_{workers}")
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "oxe_pipeline.app.cli", "convert", NAME, "--src", src]
    cmd += ["--out", out, "--no-progress", "--max-episodes", str(TIMED), "--workers", str(workers)]
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    seconds = time.perf_counter() - t
    if proc.returncode != 0:
        raise RuntimeError(f"oxe convert --workers {workers} failed:\n{proc.stderr[-3000:]}")
    shutil.rmtree(out, ignore_errors=True)
    return seconds


def _frames(src: str, n: int) -> list[bytes]:
    from oxe_pipeline.io import rlds

    key = "observation/image"
    return [f for ep in rlds.iter_episodes(src, limit=n) for f in ep["steps"][key]]


def _floor(frames: list[bytes]) -> dict:
    import cv2
    import numpy as np

    cv2.setNumThreads(1)
    t, c = time.perf_counter(), time.process_time()
    for f in frames:
        img = cv2.imdecode(np.frombuffer(f, np.uint8), cv2.IMREAD_COLOR)
        img = cv2.resize(img, (SIZE[1], SIZE[0]), interpolation=cv2.INTER_AREA)
        cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
    return {"seconds": time.perf_counter() - t, "cpu": time.process_time() - c}


_WORKER_FRAMES: list[bytes] = []


def _load_worker_frames(src: str, n: int) -> None:
    _WORKER_FRAMES[:] = _frames(src, n)


def _worker_floor() -> dict:
    return {**_floor(_WORKER_FRAMES), "frames": len(_WORKER_FRAMES)}


def _convert(src: str, out: str, episodes: int, **options) -> dict:
    from oxe_pipeline import convert
    from standardizers import registry

    shutil.rmtree(out, ignore_errors=True)
    opts = convert.ConvertOptions(progress=False, max_episodes=episodes, **options)
    t, c = time.perf_counter(), time.process_time()
    result = convert.convert(registry.get(NAME), src, out, opts)
    return {
        "seconds": time.perf_counter() - t,
        "cpu": time.process_time() - c,
        "frames": sum(result.steps.values()),
    }


def _session(src: str) -> None:
    """Floor, floor in both workers at once, 1 worker, 2 workers, for ROUNDS rounds; then one
    run of the DirectRunner's 2 worker processes. One JSON line per measurement."""
    import distributed

    from benchmarks import bench_convert as module  # by reference: the workers import it

    def emit(what: str, row: dict) -> None:
        print(json.dumps({"what": what, **row}), flush=True)

    frames = _frames(src, TIMED)
    out = os.path.join(BENCH_DIR, "convert_out")
    import dask

    # dask's statistical profiler samples every worker thread's stack each 10 ms: ~20% of a
    # conversion worker's CPU on this machine, so a conversion cluster runs without it
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        cluster = distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        )
    client = distributed.Client(cluster)
    workers = list(client.scheduler_info()["workers"])
    dask = {
        "runner": "DaskRunner",
        "pipeline_args": (f"--dask_client_address={cluster.scheduler_address}",),
    }
    try:
        _convert(src, out, WARM)  # imports, first-run costs
        client.run(_warm_worker)
        client.run(module._load_worker_frames, src, PAIR)
        _convert(src, out, WARM, **dask)
        for _ in range(ROUNDS):
            emit("floor", {**_floor(frames), "frames": len(frames)})
            pair = [client.submit(module._worker_floor, workers=[w], pure=False) for w in workers]
            both = client.gather(pair)
            emit(
                "pair",
                {
                    "seconds": max(r["seconds"] for r in both),
                    "cpu": sum(r["cpu"] for r in both),
                    "frames": both[0]["frames"],
                },
            )
            emit("one", _convert(src, out, TIMED))
            before = sum(client.run(time.process_time).values())
            row = _convert(src, out, TIMED, **dask)
            row["worker_cpu"] = sum(client.run(time.process_time).values()) - before
            emit("two", row)
        client.run(module._load_worker_frames, src, 0)
        processes = ("--direct_running_mode=multi_processing", "--direct_num_workers=2")
        emit("processes", _convert(src, out, TIMED, pipeline_args=processes))
    finally:
        client.close()
        cluster.close()
        shutil.rmtree(out, ignore_errors=True)


def _rss(src: str, episodes: int) -> None:
    from oxe_pipeline.core import resources

    out = os.path.join(BENCH_DIR, f"convert_rss_{episodes}")
    row = _convert(src, out, episodes, episodes_per_shard=episodes)
    shutil.rmtree(out, ignore_errors=True)
    print(json.dumps({**row, "peak_rss_mb": resources.peak_rss_mb()}), flush=True)


def _warm_worker() -> None:
    """What a standing worker has imported before its first task."""
    import apache_beam  # noqa: F401
    import cv2  # noqa: F401

    import oxe_pipeline.convert.pipeline  # noqa: F401


if __name__ == "__main__":
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    if sys.argv[1] == "session":
        _session(sys.argv[2])
    else:  # rss SRC EPISODES
        _rss(sys.argv[2], int(sys.argv[3]))
