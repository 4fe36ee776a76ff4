"""One stream configuration in its own process, so its peak RSS is its own. Prints JSON."""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("manifest")
    p.add_argument("--buffer", type=int, required=True)
    p.add_argument("--batches", type=int, default=200)
    p.add_argument("--mode", choices=["stream", "floor"], default="stream")
    p.add_argument(
        "--rss-every",
        type=int,
        default=0,
        help="sample RSS every N batches (memory-bound benchmark)",
    )
    args = p.parse_args()
    from oxe_pipeline.core import resources, schema
    from oxe_pipeline.stream import Stream, frames, interleave, manifest

    m = manifest.load_manifest(args.manifest)
    settings = manifest.settings_of(m, shuffle_buffer=args.buffer)
    if args.mode == "floor":
        # the same samples' images, decoded (and resized) once each in a plain loop
        source = interleave.SampleSource(m, settings, "train", seed=settings.seed)
        todo = []
        for _ in range(args.batches * settings.batch_size):
            f, _ = source.next()
            needed = {}
            for r in schema.STREAMED_CAMERA_ROLES:
                for x in (f["obs"][r] or []) + [f["goal"][r]]:
                    if x is not None:
                        needed[(id(x), r)] = (x, settings.image_sizes[r])
            todo.append(list(needed.values()))
        t0 = time.perf_counter()
        for items in todo:
            for data, size in items:
                frames.decode_floor([data], size)
        dt = time.perf_counter() - t0
        print(
            json.dumps(
                {
                    "samples_per_s": len(todo) / dt,
                    "images_per_sample": sum(map(len, todo)) / len(todo),
                }
            )
        )
        return
    t_open = time.perf_counter()
    s = Stream(m, shuffle_buffer=args.buffer)
    next(s)
    first = time.perf_counter() - t_open
    rss = []
    t0 = time.perf_counter()
    for i in range(args.batches):
        next(s)
        if args.rss_every and (i + 1) % args.rss_every == 0:
            rss.append([(i + 1) * settings.batch_size, resources.process_rss_mb()])
    dt = time.perf_counter() - t0
    s.close()
    print(
        json.dumps(
            {
                "samples_per_s": args.batches * settings.batch_size / dt,
                "first_batch_s": first,
                "peak_rss_mb": resources.peak_rss_mb(),
                "rss_samples": rss,
            }
        )
    )


if __name__ == "__main__":
    main()
