"""The stream at scale: Octo's 25-dataset mixture (generated small, thousands of shards):
resuming deep into a run (40k, 320k samples) from the saved stream state against a fresh start
and the old replay, start-up and samples/s against a 1-dataset mixture, RSS and open files over
a long run.

Every figure comes with a baseline measured in the same run; each configuration runs in its own
process (``python -m benchmarks.scale_stream_worker ...``), so its memory and files are its
own. Generated data is cached in bench_out/scale_stream/, and so is the state at 320k
samples with the 3 batches an uninterrupted stream gives after it (``_deep_state``: streaming
there takes minutes), kept while the manifest without its date and paths, the depth and every
project source file that run loaded are the same (else it is made again).
"""

from __future__ import annotations

import hashlib
import json
import os
import statistics
import time

from benchmarks.common import BENCH_DIR
from benchmarks.scale_stream_worker import batch_digest, run_worker
from oxe_pipeline.stream.episodes import OPEN_FILES

SCALE_DIR = os.path.join(BENCH_DIR, "scale_stream")
EPISODES = 80  # per dataset, one episode per shard: 25 x 80 = 2000 shards
LENGTH = (8, 14)
BUFFER = 10_000
BATCH = 8
DEPTH_BATCHES = 5_000  # the shallow resume depth: 40k samples, from the long run
DEEP_BATCHES = 40_000  # the resume depth: 320k samples, from a cached uninterrupted run
REPLAY_ONCE_S = 180.0  # a replay to the deep depth slower than this is measured once, not a round
LONG_BATCHES = 8_000  # the 25-dataset long run (RSS, open files, samples/s)
ONE_BATCHES = LONG_BATCHES  # the 1-dataset run
ROUNDS = 3  # start-up runs, alternating 25 and 1 datasets, resumed and fresh
ONE_DATASET = "bridge_dataset"


# ----------------------------------------------------------------------------------- data


def _names() -> list[tuple[str, float]]:
    from mixtures import load_mixture

    return [(d.name, d.multiplier) for d in load_mixture("oxe_magic_soup").datasets]


def _data() -> str:
    """The 25 datasets, generated and converted once (64x64 / 32x32 images, 1 episode a shard)."""
    from oxe_pipeline import convert
    from oxe_pipeline.synth import samples
    from standardizers import registry

    data_dir = os.path.join(SCALE_DIR, "std")
    for name, _ in _names():
        done = os.path.join(SCALE_DIR, "done", name)
        if os.path.exists(done):
            continue
        raw = os.path.join(SCALE_DIR, "raw")
        src = samples.generate_dataset(name, raw, episodes={"train": EPISODES}, length=LENGTH)
        opts = convert.ConvertOptions(
            progress=False,
            image_size=(64, 64),
            wrist_size=(32, 32),
            episodes_per_shard=1,
            overwrite=True,
        )
        convert.convert(registry.get(name), src, data_dir, opts)
        os.makedirs(os.path.dirname(done), exist_ok=True)
        open(done, "w").close()
    return data_dir


def _manifest(data_dir: str, names: list[tuple[str, float]], label: str) -> str:
    from oxe_pipeline.stream import manifest

    mix = os.path.join(SCALE_DIR, f"{label}.toml")
    with open(mix, "w") as f:
        f.write(f'name = "{label}"\n')
        for name, mult in names:
            f.write(f'[[datasets]]\nname = "{name}"\nmultiplier = {mult}\n')
        f.write(
            f"[stream]\nshuffle_buffer = {BUFFER}\nbatch_size = {BATCH}\n"
            "image_sizes = {primary = [64, 64], wrist = [32, 32]}\n"
        )
    out = os.path.join(SCALE_DIR, f"{label}_manifest.json")
    manifest.write_manifest(manifest.build_manifest(mix, data_dir), out)
    return out


def _code(sources: list[str]) -> str:
    from oxe_pipeline.core import paths

    h = hashlib.sha256()
    for rel in sources:
        with open(os.path.join(paths.REPO_ROOT, rel), "rb") as f:
            h.update(rel.encode() + b"\0" + f.read())
    return h.hexdigest()


def _deep_key(m25: str) -> str:
    """What the deep state and its batches depend on, but for the code (``_code``): the manifest
    without its date and paths, the depth, the libraries' versions, how a batch is digested."""
    import inspect

    import cv2
    import numpy as np

    with open(m25) as f:
        m = json.load(f)
    m.pop("created", None)
    for d in m["datasets"]:  # where the data lies is not what it is (its fingerprint)
        d.pop("path", None)
    text = json.dumps([m, DEEP_BATCHES, BATCH, np.__version__, cv2.__version__], sort_keys=True)
    return hashlib.sha256((text + inspect.getsource(batch_digest)).encode()).hexdigest()


def _deep_state(m25: str) -> tuple[str, dict]:
    """(the state file after ``DEEP_BATCHES`` batches of an uninterrupted stream, its meta: the
    next 3 batches' digests, the time the state took, whether made in this run), cached while
    the key and the code the run loaded are the same."""
    key = _deep_key(m25)
    prefix = os.path.join(SCALE_DIR, f"state_{DEEP_BATCHES * BATCH}_")
    state_file, meta_file = f"{prefix}{key[:12]}.json", f"{prefix}{key[:12]}.meta.json"
    try:
        with open(meta_file) as f:
            meta = json.load(f)
        with open(state_file) as f:
            ok = json.load(f)["samples"] == DEEP_BATCHES * BATCH and meta["key"] == key
        if ok and _code(meta["sources"]) == meta["code"]:
            return state_file, {**meta, "made_now": False}
    except (OSError, ValueError, KeyError):
        pass
    for stale in (p for p in os.listdir(SCALE_DIR) if p.startswith(os.path.basename(prefix))):
        os.remove(os.path.join(SCALE_DIR, stale))
    t0 = time.perf_counter()
    deep = run_worker(
        "long", m25, "--batches", str(DEEP_BATCHES + 3), "--state-at", str(DEEP_BATCHES),
        "--out", state_file,
    )  # fmt: skip
    meta = {k: deep[k] for k in ("sources", "after_state", "state_s", "samples_per_s")}
    meta.update(key=key, code=_code(deep["sources"]), run_s=time.perf_counter() - t0)
    with open(meta_file, "w") as f:
        json.dump(meta, f)
    return state_file, {**meta, "made_now": True}


def _slope(series: list, since: int) -> float:
    """Least-squares slope of RSS in MB per 1000 batches over the points from batch ``since``."""
    pts = [(i, rss) for i, rss, *_ in series if i >= since]
    mx = statistics.fmean(i for i, _ in pts)
    my = statistics.fmean(r for _, r in pts)
    var = sum((i - mx) ** 2 for i, _ in pts)
    return 1000 * sum((i - mx) * (r - my) for i, r in pts) / var


def _median(runs: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def run():
    t0 = time.perf_counter()
    data_dir = _data()
    names = _names()
    m25 = _manifest(data_dir, names, "soup25")
    m1 = _manifest(data_dir, [(ONE_DATASET, 1.0)], "one")
    shards = {
        n: sum(".tfrecord-" in f for f in os.listdir(p))
        for n, p in ((d["name"], d["path"]) for d in json.load(open(m25))["datasets"])
    }
    yield (
        f"Octo's oxe_magic_soup: {len(shards)} datasets generated in their real schemas "
        f"({EPISODES} episodes of {LENGTH[0]}-{LENGTH[1]} steps each, 64x64 / 32x32 images, one "
        f"episode a shard: {sum(shards.values())} shards; data ready after "
        f"{time.perf_counter() - t0:.0f} s); shuffle buffer {BUFFER}, batch {BATCH}"
    )
    state_file = os.path.join(SCALE_DIR, "state.json")
    long = run_worker(
        "long", m25, "--batches", str(LONG_BATCHES), "--state-at", str(DEPTH_BATCHES),
        "--out", state_file,
    )  # fmt: skip
    one = run_worker("long", m1, "--batches", str(ONE_BATCHES))
    deep_file, deep = _deep_state(m25)
    states = {DEPTH_BATCHES: (state_file, long), DEEP_BATCHES: (deep_file, deep)}
    runs = {k: [] for k in ("fresh25", "fresh1")}
    runs.update({(k, n): [] for k in ("restored", "replayed") for n in states})
    for _ in range(ROUNDS):  # alternating, so a slow spell of the shared machine hits all
        runs["fresh25"].append(run_worker("first", m25))
        runs["fresh1"].append(run_worker("first", m1))
        for n, (path, _) in states.items():
            runs["restored", n].append(run_worker("first", m25, "--state", path))
            done = runs["replayed", n]
            if not done or n != DEEP_BATCHES or done[0]["first_batch_s"] < REPLAY_ONCE_S:
                done.append(run_worker("first", m25, "--state", path, "--replay"))
    for n, (path, made) in states.items():
        restored, replayed = runs["restored", n], runs["replayed", n]
        exact = all(r["digests"] == made["after_state"] for r in restored + replayed)
        assert exact, (
            f"a stream resumed after {n} batches ({path}) gave other batches than the "
            "uninterrupted one"
        )
        assert all(r["replayed"] == 0 for r in restored)
        assert all(r["replayed"] == n * BATCH for r in replayed)
    yield from _resume_lines(states, runs)
    yield from _scale_lines(shards, long, one, runs["fresh25"], runs["fresh1"])
    yield from _memory_lines(shards, long, one)


def _state_size(path: str) -> tuple[float, int]:
    """(MB of JSON, buffered frame references) of a state file."""
    with open(path) as f:
        held = len(json.load(f)["source"]["buffer"]["t"])
    return os.path.getsize(path) / 1e6, held


def _resume_lines(states, runs):
    fresh = runs["fresh25"]
    f0, o0 = _median(fresh, "first_batch_s"), _median(fresh, "open_s")
    yield (
        "(a) resuming from the saved stream state, against a fresh start and the old replay "
        f"(medians of {ROUNDS} runs, each its own process, from before the stream is built to "
        "its first 3 batches)"
    )
    r, p = {}, {}
    for n, (path, made) in states.items():
        restored, replayed = runs["restored", n], runs["replayed", n]
        r[n], p[n] = _median(restored, "first_batch_s"), _median(replayed, "first_batch_s")
        q0 = _median(restored, "open_s")
        mb, held = _state_size(path)
        how = "this run's long run" if n == DEPTH_BATCHES else "an uninterrupted run, "
        if n != DEPTH_BATCHES:
            how += "made this run" if made["made_now"] else f"cached in {os.path.basename(path)}"
        yield (
            f"  at {n * BATCH} samples ({n} batches): restored {r[n]:.2f} s, a fresh start "
            f"{f0:.2f} s -> {r[n] / f0:.2f}x a fresh start; the old replay {p[n]:.2f} s "
            f"(median of {len(replayed)}) -> {p[n] / f0:.1f}x a fresh start, restoring is "
            f"{p[n] / r[n]:.1f}x faster; of the restore, building the stream (opening the "
            f"datasets, reading the state file, restoring) {q0:.2f} s, {o0:.2f} s fresh"
        )
        yield (
            f"    the state: {mb:.2f} MB of JSON for {held} buffered frame references, taken "
            f"in {made['state_s'] * 1000:.0f} ms by {how}; the next 3 batches equal the "
            "uninterrupted stream's (restored and replayed)"
        )
    a, b = DEPTH_BATCHES, DEEP_BATCHES
    yield (
        f"  from {a * BATCH} to {b * BATCH} samples the restore takes {r[b] / r[a]:.2f}x as "
        f"long (it reads the state and a few episodes; the buffer's frames are rebuilt as they "
        f"leave it), the replay {p[b] / p[a]:.1f}x (+{(p[b] - p[a]) / ((b - a) * BATCH) * 1e6:.0f}"
        " us a sample of depth)"
    )


def _scale_lines(shards, long, one, fresh25, fresh1):
    n = len(shards)
    yield (
        f"(b) start-up and throughput: {n} datasets ({sum(shards.values())} shards) against "
        f"1 ({ONE_DATASET}, {shards[ONE_DATASET]} shards), same buffer and batch"
    )
    o25, o1 = _median(fresh25, "open_s"), _median(fresh1, "open_s")
    f25, f1 = _median(fresh25, "first_batch_s"), _median(fresh1, "first_batch_s")
    l25, l1 = _median(fresh25, "load_manifest_s"), _median(fresh1, "load_manifest_s")
    yield (
        f"  opening the stream (record indexes, no shard scanned): {o25:.2f} s vs {o1:.2f} s "
        f"-> {o25 / o1:.1f}x for {n}x the datasets ({(o25 - o1) / (n - 1) * 1000:.0f} ms a "
        "dataset more)"
    )
    yield (
        f"  first batch (opening + filling the {BUFFER}-frame buffer + 3 batches): {f25:.2f} s "
        f"vs {f1:.2f} s -> {f25 / f1:.2f}x; load_manifest with fingerprint checks: "
        f"{l25 * 1000:.0f} ms vs {l1 * 1000:.0f} ms"
    )
    s25, s1 = long["samples_per_s"], one["samples_per_s"]
    i25, i1 = long["images_per_sample"], one["images_per_sample"]
    yield (
        f"  samples/s over {LONG_BATCHES} batches: {s25:.0f} vs {s1:.0f} -> {s25 / s1:.2f}x; "
        f"the mixture decodes {i25:.2f} images a sample (wrist cameras), {ONE_DATASET} "
        f"{i1:.2f}: images/s {s25 * i25:.0f} vs {s1 * i1:.0f} -> {s25 * i25 / (s1 * i1):.2f}x"
    )


def _memory_lines(shards, long, one):
    series = long["series"]
    half = LONG_BATCHES // 2
    slope, slope1 = _slope(series, half), _slope(one["series"], ONE_BATCHES // 2)
    most, most1 = max(p[2] for p in series), max(p[2] for p in one["series"])
    yield (
        f"(c) memory and files over {LONG_BATCHES} batches ({LONG_BATCHES * BATCH} samples, "
        f"{LONG_BATCHES * BATCH / BUFFER:.0f} buffer turnovers) of the {len(shards)}-dataset mix"
    )
    yield (
        f"  RSS {series[0][1]:.0f} MB at batch 100 -> {series[-1][1]:.0f} MB at the end "
        f"(peak {long['peak_rss_mb']:.0f} MB; the 1-dataset run's peak "
        f"{one['peak_rss_mb']:.0f} MB -> {long['peak_rss_mb'] / one['peak_rss_mb']:.2f}x); slope "
        f"over the second half {slope:+.2f} MB per 1000 batches (1-dataset run {slope1:+.2f})"
    )
    yield (
        f"  open files: at most {most} (the 1-dataset run: {most1} -> {most / most1:.2f}x), of "
        f"them shard files at most {max(p[3] for p in series)} (the LRU's limit is "
        f"{OPEN_FILES}) while {sum(shards.values())} shards were read "
        f"({long['shards_opened']} opens; at batch 100: {series[0][2]} files, at the end "
        f"{series[-1][2]})"
    )
