"""The demo report's table of verdicts per pair of seeds (``oxe demo --seeds 0,1,2,3,...``):
whether the demo's claims survive the choice of seeds, each with its effect and spread."""

from __future__ import annotations

from typing import Any


def pairs_table(pairs: list[dict[str, Any]], seeds: list[int]) -> list[str]:
    """Each pair of seeds' three verdicts with their effects (gap, larger spread), and how many
    pairs each verdict holds in: whether the demo's claims survive the choice of seeds."""
    lines = [
        "## The verdicts per pair of seeds",
        "",
        "Each row judges one pair of seeds alone, as the default demo does with its two. "
        "Cells: gap between the means (larger of the two spreads); yes when the gap is the larger.",
        "",
        "| seeds | 1: error vs mean action | 1: worst moving dim | 2: gripper error, aligned vs unaligned "
        "| 3: learned vs balanced, mean | 3: worst dataset | verdicts 1 / 2 / 3 |",
        "|---|---|---|---|---|---|---|",
    ]
    count = dict.fromkeys(pairs[0]["verdicts"], 0) if pairs else {}

    def cell(g: dict[str, Any]) -> str:
        return f"{g['gap']:+.3f} ({g['spread']:.3f})"

    for p in pairs:
        v, lv = p["verdict"], p["learned_verdict"]
        dim, worst = min(v["per_dim"].items(), key=lambda kv: kv[1]["gap"] - kv[1]["spread"])
        flags = " / ".join("yes" if x else "no" for x in p["verdicts"].values())
        for k, x in p["verdicts"].items():
            count[k] += bool(x)
        lines.append(
            f"| {seeds[p['runs'][0]]}, {seeds[p['runs'][1]]} | {cell(v['error'])} | {dim} {cell(worst)} | "
            f"{cell(v['gripper'])} | {cell(lv['mean_error'])} | {cell(lv['worst_dataset_error'])} | {flags} |"
        )
    lines += [
        "",
        "Pairs in which each verdict holds: "
        + ", ".join(f"{k.replace('_', ' ')} {n} of {len(pairs)}" for k, n in count.items())
        + ".",
        "",
    ]
    return lines


def merge_results(paths: list[str]) -> tuple[dict[str, list], dict, list[int]]:
    """Several demo runs' results.json (the same configuration, other seeds) -> their per-seed
    scores by kind, in seed order, the mean-action baseline and the seeds. Refuses runs whose
    configuration or baseline differ: their pairs would not be comparable."""
    import json

    scores: dict[str, list] = {}
    seeds: list[int] = []
    first: dict[str, Any] | None = None
    for path in paths:
        with open(path) as f:
            r = json.load(f)
        fixed = {k: v for k, v in r["choice"].items() if k not in MAY_DIFFER}
        if first is None:
            first = {"choice": fixed, "baseline": r["evaluation"]["mean_action"]}
        elif fixed != first["choice"] or r["evaluation"]["mean_action"] != first["baseline"]:
            raise ValueError(f"{path}: another configuration than {paths[0]}'s")
        seeds += r["seeds"]
        for kind, runs in r["evaluation"].items():
            if kind != "mean_action":
                scores.setdefault(kind, []).extend(runs)
    assert first is not None, "no results given"
    return scores, first["baseline"], seeds


# what may differ between runs that are merged: the number of runs and the timings
MAY_DIFFER = ("runs", "probe_s_per_step", "estimated_minutes", "limit_minutes")


def main(argv: list[str] | None = None) -> None:
    """``python -m oxe_pipeline.app.demo_pairs RESULTS.json [...]``: the per-pair verdict table
    of one or more demo runs (e.g. ``oxe demo --seeds 2,3,4,5`` and the default's 0,1)."""
    import sys

    from oxe_pipeline.app.demo_train import summarize  # lazily: it loads JAX

    scores, baseline, seeds = merge_results(list(argv if argv is not None else sys.argv[1:]))
    print("\n".join(pairs_table(summarize(scores, baseline)["pairs"], seeds)))


if __name__ == "__main__":
    main()
