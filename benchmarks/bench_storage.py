"""Storage: the stream and conversion straight from s3:// on a local S3 server (moto, on the
same cores) behind our fault proxy's added latency, against the same bucket with nothing added
and against local disk, all in this run.

- data: a generated bridge_dataset of EPISODES episodes converted at 256x256 into bench_out/
  (cached), then uploaded to the server; its raw source (CONVERT_EPISODES episodes) too.
- stream: `oxe mix sample --batches BATCHES --json` (batch 32, shuffle buffer 2000, as the issue
  measured) in a fresh process each, from local disk, from the bucket through the proxy with
  nothing added, and through the proxy adding 50 and 100 ms to every request; samples/s after
  the first batch, peak RSS, the reads' mean latency. Also the bucket without the proxy.
- conversion: `oxe convert` of the raw source in the bucket to local disk, through the proxy
  with nothing added and with 50 ms; frames/s.
- ROUNDS rounds alternate the configurations; figures are medians.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import time

from benchmarks.common import BENCH_DIR
from oxe_pipeline.core import paths

sys.path.insert(0, os.path.join(paths.REPO_ROOT, "tests"))  # the test servers and the proxy

EPISODES = 240
CONVERT_EPISODES = 60
BATCHES = 120
ROUNDS = 2
LATENCIES_MS = (50, 100)
MIXTURE = """name = "storage_bench"
[[datasets]]
name = "bridge_dataset"
[stream]
batch_size = 32
shuffle_buffer = 2000
"""


def _oxe(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    out = subprocess.run(
        [sys.executable, "-m", "oxe_pipeline.app.cli", *args],
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {}), "PYTHONWARNINGS": "ignore"},
    )
    if out.returncode != 0:
        raise RuntimeError(f"oxe {' '.join(args[:2])} failed:\n{out.stderr[-3000:]}")
    return out


def _data() -> tuple[str, str]:
    """(local data dir with the converted dataset, raw source of CONVERT_EPISODES episodes)."""
    from oxe_pipeline import convert
    from oxe_pipeline.synth import samples
    from standardizers import registry

    root = os.path.join(BENCH_DIR, f"storage_{EPISODES}")
    data, done = os.path.join(root, "data"), os.path.join(root, "complete")
    if not os.path.exists(done):
        shutil.rmtree(root, ignore_errors=True)
        raw = samples.generate_dataset(
            "bridge_dataset", os.path.join(root, "raw"), episodes={"train": EPISODES}
        )
        convert.convert(
            registry.get("bridge_dataset"), raw, data, convert.ConvertOptions(progress=False)
        )
        samples.generate_dataset(
            "bridge_dataset", os.path.join(root, "raw_small"), episodes={"train": CONVERT_EPISODES}
        )
        open(done, "w").close()
    return data, os.path.join(root, "raw_small", "bridge_dataset", "1.0.0")


def _publish(bucket_dir: str, data: str) -> None:
    """The local conversion's dataset published into ``bucket_dir`` as a conversion into a
    bucket publishes it (its raw source converted there: the same bytes, the commit marker)."""
    from oxe_pipeline import convert
    from standardizers import registry

    src = os.path.join(os.path.dirname(data), "raw", "bridge_dataset", "1.0.0")
    convert.convert(
        registry.get("bridge_dataset"), src, bucket_dir, convert.ConvertOptions(progress=False)
    )


def _manifest(data_dir: str, out: str, env: dict | None = None) -> str:
    mix = os.path.join(os.path.dirname(out), "storage_mix.toml")
    with open(mix, "w") as f:
        f.write(MIXTURE)
    _oxe("mix", "build", mix, "--data-dir", data_dir, "--out", out, env=env)
    return out


def _sample(manifest: str, env: dict) -> dict:
    out = _oxe("mix", "sample", manifest, "--batches", str(BATCHES), "--json", env=env)
    return json.loads(out.stdout)


def _convert(src: str, env: dict) -> float:
    out_dir = os.path.join(BENCH_DIR, "storage_convert_out")
    shutil.rmtree(out_dir, ignore_errors=True)
    t0 = time.perf_counter()
    _oxe("convert", "bridge_dataset", "--src", src, "--out", out_dir, "--no-progress", env=env)
    seconds = time.perf_counter() - t0
    from oxe_pipeline import stats

    frames = stats.load_statistics(os.path.join(out_dir, "bridge_dataset", "1.0.0"))[0][
        "num_transitions"
    ]
    return frames / seconds


def run():
    from fault_proxy import FaultProxy, Faults
    from storage_servers import environment, make_bucket, s3_server, upload_tree

    data, raw = _data()
    tmp = os.path.join(BENCH_DIR, "storage_tmp")
    os.makedirs(tmp, exist_ok=True)
    yield (
        f"  config: a generated bridge_dataset of {EPISODES} episodes at 256x256, batch 32, "
        f"shuffle buffer 2000, {BATCHES} batches a run; conversion of {CONVERT_EPISODES} raw "
        f"episodes; moto on 127.0.0.1; {ROUNDS} rounds; {os.cpu_count()} CPUs"
    )
    local_manifest = _manifest(data, os.path.join(tmp, "local.json"))
    with s3_server() as env, environment(env):
        make_bucket("s3://bench")
        upload_tree(raw, "s3://bench/raw/bridge_dataset/1.0.0")
        _publish("s3://bench/data", data)
        bucket_manifest = _manifest("s3://bench/data", os.path.join(tmp, "bucket.json"), env)
        stream: dict[str, list[dict]] = {}
        convert: dict[str, list[float]] = {}
        for _ in range(ROUNDS):
            stream.setdefault("local", []).append(_sample(local_manifest, env))
            stream.setdefault("bucket", []).append(_sample(bucket_manifest, env))
            for ms in (0, *LATENCIES_MS):
                with FaultProxy(env["AWS_ENDPOINT_URL"], Faults(latency_s=ms / 1000)) as px:
                    via = {**env, "AWS_ENDPOINT_URL": px.url}
                    stream.setdefault(f"+{ms}", []).append(_sample(bucket_manifest, via))
                    if ms in (0, 50):
                        src = "s3://bench/raw/bridge_dataset/1.0.0"
                        convert.setdefault(f"+{ms}", []).append(_convert(src, via))
    yield from _lines(stream, convert)


def _median(runs: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def _lines(stream: dict[str, list[dict]], convert: dict[str, list[float]]):
    base = _median(stream["+0"], "samples_per_s")
    local_rss = _median(stream["local"], "peak_rss_mb")
    for name, runs in stream.items():
        rate, rss = _median(runs, "samples_per_s"), _median(runs, "peak_rss_mb")
        reads = [next(iter(r["reads"].values())) for r in runs]
        ms = statistics.median(r["mean_read_ms"] for r in reads)
        label = {
            "local": "local disk",
            "bucket": "bucket, no proxy",
            "+0": "bucket via proxy, nothing added",
        }.get(name, f"bucket via proxy, {name} ms")
        yield (
            f"  stream, {label}: {rate:.0f} samples/s ({rate / base:.2f}x the bucket with nothing "
            f"added), peak RSS {rss:.0f} MB ({rss / local_rss:.2f}x local), mean read {ms:.1f} ms"
        )
    c0 = statistics.median(convert["+0"])
    c50 = statistics.median(convert["+50"])
    yield (
        f"  conversion from the bucket: nothing added {c0:.0f} frames/s, +50 ms {c50:.0f} "
        f"frames/s -> {c50 / c0:.2f}x"
    )
    yield "  targets: stream >= 0.9x at +50 ms, >= 0.8x at +100 ms; conversion >= 0.8x at +50 ms; RSS <= 1.5x local"


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        for text in run():
            print(text, flush=True)
