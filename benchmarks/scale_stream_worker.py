"""One configuration of ``bench_scale_stream`` in its own process, so its memory and files are
its own; prints its figures as JSON:

    python -m benchmarks.scale_stream_worker long MANIFEST --batches N [--state-at I --out F]
    python -m benchmarks.scale_stream_worker first MANIFEST [--state F [--replay]]

``long`` streams N batches (RSS and open files every 100; at batch I the stream's state, written
to F, and the next 3 batches' digests); ``first`` times the first 3 batches of a fresh stream,
one restored from a state file, or one replayed to its position.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time

ROLES = ("primary", "wrist")  # the cameras whose images a sample counts


def batch_digest(batch: dict) -> str:
    """SHA-256 of a batch's keys and arrays (text arrays by their strings), hex."""
    h = hashlib.sha256()
    for k in sorted(batch):
        v = batch[k]
        h.update(k.encode())
        h.update(v.astype(str).tobytes() if v.dtype == object else v.tobytes())
    return h.hexdigest()


def _fds(under: str) -> tuple[int, int]:
    """(open file descriptors of this process, those on files under ``under``)."""
    total = shard = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        total += 1
        shard += target.startswith(under)
    return total, shard


def _sources() -> list[str]:
    """The project's source files this process has loaded (what its batches depend on)."""
    from oxe_pipeline.core import paths

    files = {getattr(mod, "__file__", None) or "" for mod in list(sys.modules.values())}
    rel = (os.path.relpath(f, paths.REPO_ROOT) for f in files if f.endswith(".py"))
    return sorted(r for r in rel if not r.startswith(("..", "benchmarks")))


def _work_long(m: dict, args) -> dict:
    """Stream ``args.batches`` batches: RSS and open files every 100; at ``args.state_at``
    consumed batches, the stream's state (written to ``args.out``) and the next batches' digests."""
    from oxe_pipeline.core import resources
    from oxe_pipeline.stream import Stream

    data_dir = os.path.realpath(os.path.dirname(os.path.dirname(m["datasets"][0]["path"])))
    t0 = time.perf_counter()
    series, after, t_state, images, samples = [], [], 0.0, 0, 0
    masks = [f"{part}/pad_mask_dict/image_{r}" for part in ("observation", "task") for r in ROLES]
    with Stream(m) as s:
        next(s)
        first = time.perf_counter() - t0
        t1 = time.perf_counter()
        for i in range(1, args.batches):
            if i == args.state_at:
                t = time.perf_counter()
                state = s.state()
                t_state = time.perf_counter() - t
                with open(args.out, "w") as f:
                    json.dump(state, f)
            b = next(s)
            images += sum(int(b[k].sum()) for k in masks if k in b)
            samples += len(b["action"])
            if args.state_at <= i < args.state_at + 3:
                after.append(batch_digest(b))
            if i % 100 == 0:
                series.append([i, resources.process_rss_mb(), *_fds(data_dir)])
        dt = time.perf_counter() - t1
        opened = s.source.files.opened
    return {
        "first_batch_s": first,
        "samples_per_s": samples / dt,
        "images_per_sample": images / samples,
        "series": series,
        "after_state": after,
        "state_s": t_state,
        "shards_opened": opened,
        "peak_rss_mb": resources.peak_rss_mb(),
        "sources": _sources(),
    }


def _work_first(m: dict, args) -> dict:
    """Time to the first batch: fresh, restored from a state file, or replayed to its position."""
    from oxe_pipeline.stream import Stream

    t0 = time.perf_counter()
    resume = None
    if args.state:
        with open(args.state) as f:
            resume = json.load(f)
        if args.replay:  # what an old checkpoint holds: the position only
            resume = {k: v for k, v in resume.items() if k != "source"}
    with Stream(m, resume=resume) as s:
        t_open = time.perf_counter() - t0
        batches = [next(s) for _ in range(3)]
        first = time.perf_counter() - t0
        replayed = s.replayed
    return {
        "open_s": t_open,
        "first_batch_s": first,
        "digests": [batch_digest(b) for b in batches],
        "replayed": replayed,
    }


def worker(argv: list[str]) -> None:
    """One configuration (``long`` or ``first`` run of a manifest, see the module docstring) ->
    its figures as one line of JSON on stdout."""
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["long", "first"])
    p.add_argument("manifest")
    p.add_argument("--batches", type=int, default=0)
    p.add_argument("--state-at", type=int, default=-1)
    p.add_argument("--out", default="")
    p.add_argument("--state", default="")
    p.add_argument("--replay", action="store_true")
    args = p.parse_args(argv)
    import tensorflow_datasets  # noqa: F401 (its one-time import is no part of the figures)

    from oxe_pipeline.stream import manifest

    t0 = time.perf_counter()
    m = manifest.load_manifest(args.manifest)  # checks every dataset's fingerprint
    load_s = time.perf_counter() - t0
    out = (_work_long if args.mode == "long" else _work_first)(m, args)
    print(json.dumps({"load_manifest_s": load_s, **out}))


def run_worker(*args: str) -> dict:
    """This module's ``worker`` in a process of its own with ``args`` -> the JSON it prints;
    RuntimeError with its stderr's tail when it fails."""
    out = subprocess.run(
        [sys.executable, "-m", "benchmarks.scale_stream_worker", *args],
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONWARNINGS="ignore"),
    )
    if out.returncode != 0:
        raise RuntimeError(f"worker {args} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    worker(sys.argv[1:])
