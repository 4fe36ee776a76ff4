"""`make bench`: run every benchmark and print its figures as ratios against same-run baselines."""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

BENCHES = [
    "bench_startup",
    "bench_stats",
    "bench_qa",
    "bench_convert",
    "bench_export",
    "bench_stream",
    "bench_torch_stream",
    "bench_storage",
    "bench_scale_stream",
    "bench_memory",
    "bench_train",
]


def main(argv: list[str]) -> int:
    import importlib

    wanted = argv or BENCHES
    for name in wanted:
        module = importlib.import_module(f"benchmarks.{name}")
        t0 = time.time()
        print(f"== {name}: {module.__doc__.strip().splitlines()[0]}", flush=True)
        for text in module.run():
            print(text, flush=True)
        print(f"   ({time.time() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
