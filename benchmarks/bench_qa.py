"""oxe qa: frames/s per worker against a floor from the same run, 2 workers against 1, a rerun
that reuses, the DirectRunner's cost, and Octo's 25-dataset soup on 64 workers on paper.

- data: a generated bridge_dataset of EPISODES episodes converted with EPISODES_PER_SHARD
  episodes a shard, and COPIES-1 copies of it under other names (every copy's episodes are
  exact duplicates of the first's, found across datasets): the whole data dir is checked.
- floor: read every record, parse it and decode the frames QA decodes (the sampled steps of
  every present camera, ``qa_frames.sampled_steps``), in full, in a plain loop in one process;
  and the same loop decoding at the reduced DCT scale QA itself decodes at (its thumbnails are
  32x32: ``image_codec.decode_small``), a stricter floor.
- checks alone: ``qa.check_shard`` over every shard in a plain loop (the per-episode checks of
  qa_episode, nothing of the run around them).
- 1 worker: ``qa.run_qa`` in this process (the default); 2 workers: ``--workers 2`` (forked).
  Whole runs: planning, the checks, the dataset pass, the duplicate pass, the files, the plot.
- the machine's parallelism: the floor loop on 2 forked processes at once (each half the
  shards) against alone: what 2 workers can get on this shared machine.
- these alternate for ROUNDS rounds (a slow spell of the shared machine hits all of them);
  figures are medians. Then once: a rerun that reuses every dataset, and the DirectRunner.
- on paper: the soup's steps (the catalog's transitions) at the measured cost per step, plus
  the decode of a wrist frame for the datasets whose standardizer maps a wrist camera, over 64
  workers each at the measured rate (and at the measured 2-worker efficiency when this shared
  machine's own 2-vs-1 shows it has two cores to give).
"""

from __future__ import annotations

import os
import shutil
import statistics
import time

from benchmarks.common import BENCH_DIR

EPISODES = 400
COPIES = 3
EPISODES_PER_SHARD = 10
ROUNDS = 3
WORKERS_ON_PAPER = 64
DATA_DIR = os.path.join(BENCH_DIR, f"qa_data_{EPISODES}")  # made once for its size
OUT_DIR = os.path.join(BENCH_DIR, "qa_out")


def _data() -> tuple[str, str]:
    """(data dir, description): a generated Bridge sample and its copies, made once."""
    from oxe_pipeline import convert
    from oxe_pipeline.stats import find_datasets
    from oxe_pipeline.synth import samples
    from standardizers import registry

    first = os.path.join(DATA_DIR, "bridge_dataset")
    if not os.path.isdir(first) or not find_datasets(first):  # made once, reused after
        src = samples.generate_dataset(
            "bridge_dataset", os.path.join(BENCH_DIR, "qa_raw"), episodes={"train": EPISODES}
        )
        options = convert.ConvertOptions(
            progress=False, episodes_per_shard=EPISODES_PER_SHARD, overwrite=True
        )
        convert.convert(registry.get("bridge_dataset"), src, DATA_DIR, options)
    for i in range(1, COPIES):
        copy = os.path.join(DATA_DIR, f"bridge_copy{i}")
        if not os.path.exists(copy):
            shutil.copytree(first, copy, ignore=shutil.ignore_patterns("oxe_qa*", ".*"))
    what = f"a generated bridge_dataset ({EPISODES} episodes, 256x256 primary camera)"
    copies = f"{COPIES - 1} cop{'y' if COPIES == 2 else 'ies'}"
    return DATA_DIR, f"{what} and {copies}, {EPISODES_PER_SHARD} episodes a shard"


def _shards(data_dir: str) -> list[tuple[str, object]]:
    """(shard path, its dataset's features) of every shard of the data dir."""
    from oxe_pipeline.io import rlds
    from oxe_pipeline.stats import find_datasets

    out = []
    for path in find_datasets(data_dir):
        source = rlds.open_source(path)
        out += [(s.path, source.features) for split in source.splits for s in source.shards[split]]
    return out


def floor(shards: list[tuple[str, object]], small: bool = False) -> tuple[int, int]:
    """Read, parse and decode the sampled frames of every present camera of the shards, in a
    plain loop (``small``: at the reduced DCT scale QA's thumbnails are decoded at, not in
    full). Out: (steps, frames decoded)."""
    from oxe_pipeline.core import schema
    from oxe_pipeline.io import image_codec, rlds
    from oxe_pipeline.stats import qa_frames

    steps = decoded = 0
    parsers = {}
    for shard, features in shards:
        parser = parsers.setdefault(id(features), rlds.EpisodeParser(features))
        for record in rlds.read_records(shard):
            ep = parser.parse(record)
            steps += len(ep["steps"][schema.ACTION_KEY])
            for role, present in (("primary", True), ("wrist", False)):
                field = schema.observation_image_key(role)
                flag = ep["episode_metadata"].get(schema.image_flag_path(role), present)
                if field not in ep["steps"] or not bool(flag):
                    continue
                frames = ep["steps"][field]
                for t in qa_frames.sampled_steps(len(frames)):
                    if small:
                        image_codec.decode_small(frames[t], qa_frames.THUMB_SIZE)
                    else:
                        image_codec.decode(frames[t])
                    decoded += 1
    return steps, decoded


def _floor_pair(shards) -> float:
    """Wall seconds of the floor loop on 2 forked processes at once, each half the shards."""
    from oxe_pipeline.core.local_pool import forked_pool

    with forked_pool(2) as pool:
        pool.submit(len, ()).result()  # both started before the clock
        pool.submit(len, ()).result()
        t0 = time.perf_counter()
        halves = [pool.submit(floor, shards[i::2]) for i in (0, 1)]
        for h in halves:
            h.result()
        return time.perf_counter() - t0


def _qa(data_dir: str, **options) -> float:
    """Seconds of one fresh `oxe qa` of the data dir into OUT_DIR (emptied first)."""
    from oxe_pipeline.stats import qa

    shutil.rmtree(OUT_DIR, ignore_errors=True)
    t0 = time.perf_counter()
    qa.run_qa(data_dir, out=OUT_DIR, progress=False, **options)
    return time.perf_counter() - t0


def checks_alone(data_dir: str) -> float:
    """Seconds of ``check_shard`` over every shard of the data dir, in a plain loop."""
    from oxe_pipeline.stats import find_datasets, qa, qa_steps

    jobs = []
    for i, path in enumerate(find_datasets(data_dir)):
        jobs += qa_steps.plan_dataset(i, path, os.path.join(OUT_DIR, "unused")).jobs
    t0 = time.perf_counter()
    for job in jobs:
        qa.check_shard(*job)
    return time.perf_counter() - t0


def _rounds(data_dir: str, shards) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {
        k: [] for k in ("floor", "floor_small", "checks", "pair", "qa1", "qa2")
    }
    for _ in range(ROUNDS):
        for key, small in (("floor", False), ("floor_small", True)):
            t0 = time.perf_counter()
            floor(shards, small)
            times[key].append(time.perf_counter() - t0)
        times["checks"].append(checks_alone(data_dir))
        times["pair"].append(_floor_pair(shards))
        times["qa1"].append(_qa(data_dir))
        times["qa2"].append(_qa(data_dir, workers=2))
    return times


def _wrist_decode_seconds(data_dir: str, n: int = 200) -> float:
    """Seconds to decode one wrist frame (the primary frame standardized to 128x128)."""
    from oxe_pipeline.core import schema
    from oxe_pipeline.io import image_codec, rlds

    path = os.path.join(data_dir, "bridge_dataset", "1.0.0")
    ep = next(rlds.iter_episodes(path))
    frame = ep["steps"][schema.observation_image_key("primary")][0]
    small = image_codec.standardize_frame(frame, schema.DEFAULT_IMAGE_SIZES["wrist"])
    t0 = time.perf_counter()
    for _ in range(n):
        image_codec.decode(small)
    return (time.perf_counter() - t0) / n


def soup_on_paper(per_step: float, wrist_frame: float, share: float) -> tuple[int, int, float]:
    """Octo's oxe_magic_soup checked on WORKERS_ON_PAPER workers at the measured rate: (datasets,
    steps, hours). In: seconds per step (a primary camera), per wrist frame decoded, the share
    of steps whose frames are decoded."""
    from mixtures import load_mixture
    from oxe_pipeline.io import catalog
    from standardizers import registry

    total_steps, seconds = 0, 0.0
    names = [d.name for d in load_mixture("oxe_magic_soup").datasets]
    for name in names:
        steps = catalog.get(name)["transitions"]["value"]
        try:
            wrist = registry.get(name).cameras.wrist is not None
        except Exception:  # a dataset the registry does not standardize: no wrist counted
            wrist = False
        total_steps += steps
        seconds += steps * (per_step + (share * wrist_frame if wrist else 0.0))
    return len(names), total_steps, seconds / WORKERS_ON_PAPER / 3600


def run() -> list[str]:
    """The figures as lines (see the module docstring)."""
    data_dir, what = _data()
    shards = _shards(data_dir)
    steps, decoded = floor(shards)  # warm: the page cache, the codec
    _qa(data_dir)
    times = _rounds(data_dir, shards)
    med = {k: statistics.median(v) for k, v in times.items()}
    from oxe_pipeline.stats import qa

    t0 = time.perf_counter()  # OUT_DIR holds the last round's run: every dataset is reused
    again = qa.run_qa(data_dir, out=OUT_DIR, progress=False)
    rerun = time.perf_counter() - t0
    assert all(d["reused"] for d in again["datasets"])
    direct = _qa(data_dir, runner="DirectRunner")
    machine = med["floor"] / med["pair"]
    scaling = med["qa1"] / med["qa2"]
    out = [f"oxe qa of {what}: {len(shards)} shards, {steps} steps, {decoded} frames decoded"]
    out.append(
        f"  1 worker: {steps / med['qa1']:.0f} steps/s ({decoded / med['qa1']:.0f} decoded "
        f"frames/s); floor {steps / med['floor']:.0f} steps/s -> {med['qa1'] / med['floor']:.2f}x "
        "the floor's time (target <= 1.5x)"
    )
    out.append(
        f"  against a floor that decodes at QA's reduced DCT scale too "
        f"({steps / med['floor_small']:.0f} steps/s): {med['qa1'] / med['floor_small']:.2f}x"
    )
    out.append(
        f"  of which the per-episode checks alone (qa_episode.check_episode): "
        f"{med['checks'] / med['floor']:.2f}x the floor's time; the run around them (plan, "
        f"dataset pass, duplicates, files, plot) {(med['qa1'] - med['checks']) / med['qa1']:.0%}"
        " of the run"
    )
    out.append(
        f"  2 workers (--workers 2): {steps / med['qa2']:.0f} steps/s -> {scaling:.2f}x one "
        f"worker (target >= 1.8x); the machine's own 2-vs-1 (the floor on 2 processes at "
        f"once): {machine:.2f}x"
    )
    out.append(
        f"  rerun, every dataset reused: {rerun:.2f} s against {med['qa1']:.2f} s fresh; "
        f"--runner DirectRunner (in-process Beam): {direct:.2f} s"
    )
    per_step = med["qa1"] / steps
    n, soup_steps, hours = soup_on_paper(per_step, _wrist_decode_seconds(data_dir), decoded / steps)
    scaled = (
        f"{hours / (scaling / 2):.2f} h at the 2-worker efficiency measured here ({scaling / 2:.0%})"
        if machine >= 1.6
        else f"how it scales is not measured here (this shared machine's own 2-vs-1: {machine:.2f}x)"
    )
    out.append(
        f"  on paper: Octo's oxe_magic_soup ({n} datasets, {soup_steps / 1e6:.1f}M steps, the "
        f"catalog's transitions) on {WORKERS_ON_PAPER} workers at {per_step * 1e3:.2f} ms a step "
        f"(+ a 128x128 wrist frame decoded where the standardizer maps one): {hours:.2f} h if "
        f"each worker keeps the rate measured here; {scaled}; reading from a bucket, the "
        "launcher's planning and the shuffles not counted"
    )
    out.append(
        "  rounds (s): "
        + ", ".join(f"{k} {' / '.join(f'{t:.2f}' for t in v)}" for k, v in times.items())
    )
    return out
