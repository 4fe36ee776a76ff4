"""The evaluation of `oxe qa`: precision and recall per flag and level of difficulty on planted
defects, and the false-positive rate on clean data.

For each schema (a standardizer's raw layout: fractal20220817_data, taco_play, kuka,
bridge_dataset, viola) it generates a clean dataset and one planted dataset per level (easy,
middle, hard: ``oxe_pipeline.synth.defects``, which knows nothing of the detector), each with
its own seed, converts them, plants a wrong dataset_statistics.json into the planted ones
(``synth.defect_stats``), runs ``qa.run_qa`` on each and compares its flags with the ground
truth; language_table (a standardizer that declares no gripper) is checked to get no flag on
every episode. The table goes to docs/qa_evaluation.md::

    .venv/bin/python -m benchmarks.qa_eval            # the full run (docs/qa_evaluation.md)
    .venv/bin/python -m benchmarks.qa_eval --small    # the test's size, printed

Images are generated at a reduced size (``--side``, the long side in pixels; the converted
cameras are 64x64 either way), which changes nothing the checks read but the time.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from typing import Any

from oxe_pipeline.core import files
from oxe_pipeline.io import catalog, rlds
from oxe_pipeline.stats import qa, qa_episode
from oxe_pipeline.synth import defect_stats, defects, samples, scene
from standardizers import registry

SCHEMAS = ("fractal20220817_data", "taco_play", "kuka", "bridge_dataset", "viola")
SMALL_SCHEMAS = ("fractal20220817_data", "taco_play", "bridge_dataset")
DECLARED = "language_table"  # declares no gripper: static_gripper must not fire on every episode
ROLES = {"taco_play": ("primary", "wrist"), "viola": ("primary", "wrist")}
COUNTS = {kind: 1 for kind in defects.KINDS if kind != "random_actions"} | {"clipped": 2}
DOC = "docs/qa_evaluation.md"


@dataclasses.dataclass
class Case:
    """One checked dataset: schema, level (None: clean), path, per-episode truth ((split,
    index) -> flags), dataset-level truth ([{flag, field, dims, level}]), its QA document and
    dataset findings."""

    schema: str
    level: str | None
    path: str
    truth: dict[tuple[str, int], set[str]]
    dataset_truth: list[dict]
    accepted: dict[tuple[str, int], set[str]] = dataclasses.field(default_factory=dict)
    flags: dict[tuple[str, int], set[str]] = dataclasses.field(default_factory=dict)
    findings: list[dict] = dataclasses.field(default_factory=list)
    wired: bool = True
    near_added: int = 0


def scaled_spec(name: str, side: int) -> dict[str, dict[str, Any]]:
    """The catalog's raw feature spec of ``name`` with every image (and depth map) scaled so its
    long side is at most ``side`` pixels."""
    spec = {}
    for path, s in catalog.feature_spec(name).items():
        shape = s.get("shape")
        is_image = s.get("class") == "Image" or (
            s.get("dtype") == "float32"
            and shape is not None
            and len(shape) == 2
            and "depth" in path
        )
        if is_image and shape and max(shape[:2]) > side:
            f = side / max(shape[:2])
            shape = [max(int(shape[0] * f), 8), max(int(shape[1] * f), 8), *shape[2:]]
            s = dict(s, shape=shape)
        spec[path] = s
    return spec


def _options():
    from oxe_pipeline import convert  # lazily: Beam is imported with it

    return convert, convert.ConvertOptions(
        progress=False, image_size=(64, 64), wrist_size=(32, 32), episode_filter=False
    )


def _generate(name, raw, episodes, seed, side, plan=None, level=None):
    """Generate (and plant) one raw dataset; out: (raw path, truth, dataset truth)."""
    kwargs = {"spec": scaled_spec(name, side), "version": catalog.get(name).get("version")}
    if plan is None:
        return samples.generate_dataset(name, raw, episodes=episodes, seed=seed, **kwargs), {}, []
    std = registry.get(name)
    stuck = None if defects.action_from_state(std) else level  # it would move the actions
    roles = ROLES.get(name, ("primary",))
    path, truth = defects.generate_with_defects(
        name, raw, plan, roles=roles, seed=seed, stuck=stuck, episodes=episodes, **kwargs
    )
    dataset_truth = files.read_json(files.join(path, defects.DATASET_TRUTH_FILE)) if stuck else []
    return path, truth, dataset_truth


def build(base: str, schemas, episodes: int, side: int, seed: int = 0) -> list[Case]:
    """Generate, plant and convert every dataset of the evaluation under ``base``."""
    convert, options = _options()
    cases = []
    jobs = [(name, None) for name in (*schemas, DECLARED)]
    jobs += [(name, level) for name in schemas for level in defects.LEVELS]
    for k, (name, level) in enumerate(jobs):
        std = registry.get(name)
        tag = f"{name}-{level or 'clean'}"
        split = {"train": episodes}
        plan = None
        if level is not None:
            counts = {kind: n for kind, n in COUNTS.items() if defects.survives(kind, std)}
            plan = defects.plan_defects(split, counts, seed=seed + k, level=level)
        raw, truth, dataset_truth = _generate(
            name, os.path.join(base, "raw", tag), split, seed + 100 + k, side, plan, level
        )
        path = convert.convert(std, raw, os.path.join(base, "std", tag), options).path
        if level is not None:
            dataset_truth.append(defect_stats.plant_statistics_defect(path, level))
        accepted = defects.read_truth(raw, also_right=True) if level else {}
        cases.append(Case(name, level, path, truth, dataset_truth, accepted))
    return cases


def _fallback(case: Case, doc: dict) -> None:
    """What qa.py does not do yet, done here the way it will: the dataset-level findings
    (``dataset_pass`` with the statistics and the declared design) and the near duplicates
    (episodes sharing a bucket key whose signatures ``near_duplicates`` accepts, a later one
    marked; exact duplicates keep their flag)."""
    conversion = rlds.read_conversion(case.path)
    declared = qa_episode.declared_design(conversion)
    encoding = conversion.get("action_encoding")
    name = qa.dataset_name(case.path)
    pairs = [
        qa_episode.check_episode(ep, name, split, i, encoding, declared)
        for split in sorted(rlds.open_source(case.path).splits)
        for i, ep in enumerate(rlds.iter_episodes(case.path, split))
    ]
    records = [r for r, _ in pairs]
    stats = files.read_json(files.join(case.path, "dataset_statistics.json"))
    out = qa_episode.dataset_pass(name, encoding, records, [a for _, a in pairs], stats, declared)
    case.findings = out["dataset_findings"]
    doc_flags = {(e["split"], e["index"]): set(e["flags"]) for e in doc["episodes"]}
    seen: dict[bytes, list] = {}
    for r in sorted(records, key=lambda r: (r.split, r.index)):
        slot = (r.split, r.index)
        earlier = [o for key in r.near_keys for o in seen.get(key, [])]
        if "duplicate" not in case.flags[slot] and any(
            o.key != r.key and qa_episode.near_duplicates(o.signature, r.signature) for o in earlier
        ):
            case.flags[slot].add("near_duplicate")
            case.near_added += "near_duplicate" not in doc_flags.get(slot, set())
        for key in r.near_keys:
            seen.setdefault(key, []).append(r)
    case.wired = False


def check(case: Case) -> None:
    """Run `oxe qa` on one case and keep its flags and dataset findings."""
    qa.run_qa(case.path, progress=False)
    doc = qa.load_qa(case.path)
    case.flags = {(e["split"], e["index"]): set(e["flags"]) for e in doc["episodes"]}
    if "dataset_findings" in doc:
        case.findings = doc["dataset_findings"]
    else:
        _fallback(case, doc)


def world_constant(case: Case) -> set[tuple[str, int]]:
    """(field, dim) the generated world never varies: the motion dims ``scene.action_bounds``
    gives no range (roll and pitch), in the action and in the pose part of the proprio, and the
    proprio dims past the canonical 7 (the generator writes zeros there)."""
    low, high = scene.action_bounds()
    fixed = [int(d) for d in range(len(low)) if low[d] == high[d]]
    out = {("action", d) for d in fixed} | {("proprio", d) for d in fixed}
    width = rlds.read_conversion(case.path)["layout"]["proprio_dim"]
    return out | {("proprio", d) for d in range(7, width)}


def score(cases: list[Case]) -> dict[str, Any]:
    """Counts per flag and level (want, have, hit), clean false positives per flag, the
    dataset-level findings per level, and datasets with a flag on every episode."""
    per: dict[tuple[str, str], list[int]] = {}
    clean: dict[str, list[int]] = {}
    dataset: dict[tuple[str, str], list[int]] = {}
    everywhere = []
    for case in cases:
        for flag in qa.FLAGS:
            have = {k for k, v in case.flags.items() if flag in v}
            if have and len(have) == len(case.flags):
                everywhere.append(f"{case.schema} ({case.level or 'clean'}): {flag}")
            if case.level is None:
                c = clean.setdefault(flag, [0, 0])
                c[0] += len(have)
                c[1] += len(case.flags)
                continue
            want = {k for k, v in case.truth.items() if flag in v}
            right = {k for k, v in case.accepted.items() if flag in v}
            row = per.setdefault((flag, case.level), [0, 0, 0, 0])
            row[0] += len(want)
            row[1] += len(have)
            row[2] += len(want & have)
            row[3] += len(right & have)
        if case.schema != DECLARED:  # its zeros() dims are the standardizer's, not the world's
            _score_dataset(case, dataset)
    return {"per": per, "clean": clean, "dataset": dataset, "everywhere": everywhere}


def _score_dataset(case: Case, out: dict[tuple[str, str], list[int]]) -> None:
    """Dataset-level findings against the truth: per (flag, level) [planted, found, false]."""
    level = case.level or "clean"
    allowed = world_constant(case)
    for t in case.dataset_truth:
        allowed |= {(t["field"], d) for d in t["dims"]}
    found = {
        (f["field"], d)
        for f in case.findings
        if f["flag"] == "constant_dimension"
        for d in f["dims"]
    }
    stats_found = any(f["flag"] == "statistics_mismatch" for f in case.findings)
    for flag in qa_episode.DATASET_FLAGS:
        row = out.setdefault((flag, level), [0, 0, 0])
        planted = [t for t in case.dataset_truth if t["flag"] == flag]
        row[0] += len(planted)
        if flag == "constant_dimension":
            row[1] += sum(all((t["field"], d) in found for d in t["dims"]) for t in planted)
            row[2] += len(found - allowed)
        else:
            row[1] += int(bool(planted) and stats_found)
            row[2] += int(not planted and stats_found)


def _ratio(num: int, den: int) -> str:
    return f"{num / den:.2f}" if den else "-"


def table(result: dict[str, Any], cases: list[Case], seconds: float) -> str:
    """The evaluation as Markdown: what ran, then the tables."""
    schemas = sorted({c.schema for c in cases if c.level is not None})
    n = sum(len(c.flags) for c in cases)
    lines = [
        f"Schemas: {', '.join(schemas)} (+ {DECLARED}, clean, for the declared design); "
        f"{len(cases)} datasets, {n} episodes; {seconds:.0f} s.",
        "",
        "| flag | level | planted | flagged | found | flagged right | precision | recall |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for flag in qa.FLAGS:
        for level in defects.LEVELS:
            want, have, hit, right = result["per"].get((flag, level), [0, 0, 0, 0])
            lines.append(
                f"| {flag} | {level} | {want} | {have} | {hit} | {right} "
                f"| {_ratio(right, have)} | {_ratio(hit, want)} |"
            )
    lines += [
        "",
        "| dataset flag | level | planted | found | false findings |",
        "|---|---|---|---|---|",
    ]
    for flag in qa_episode.DATASET_FLAGS:
        for level in ("clean", *defects.LEVELS):
            want, hit, false = result["dataset"].get((flag, level), [0, 0, 0])
            lines.append(f"| {flag} | {level} | {want} | {hit} | {false} |")
    lines += ["", "| flag | clean episodes flagged | false-positive rate |", "|---|---|---|"]
    for flag in qa.FLAGS:
        have, total = result["clean"].get(flag, [0, 0])
        lines.append(f"| {flag} | {have} of {total} | {_ratio(have, total)} |")
    lines += [
        "",
        "A flag on every episode of a dataset: " + (", ".join(result["everywhere"]) or "none"),
    ]
    if not all(c.wired for c in cases):
        near = sum(c.near_added for c in cases)
        lines += [
            "",
            "The dataset findings were computed by `qa_episode.dataset_pass` with the dataset's "
            "statistics and declared design, as qa.py is to call it (this qa.py does not write "
            "them into oxe_qa.json yet); "
            + (
                f"{near} near duplicates were marked the same way (by bucket key and "
                "`near_duplicates`), which this qa.py did not mark."
                if near
                else "the near duplicates are qa.run_qa's own."
            ),
        ]
    return "\n".join(lines) + "\n"


def run(base: str, schemas=SCHEMAS, episodes: int = 24, side: int = 96, seed: int = 0):
    """Build, check and score everything under ``base``. Out: (result, cases, seconds)."""
    start = time.monotonic()
    cases = build(base, schemas, episodes, side, seed)
    for case in cases:
        check(case)
    return score(cases), cases, time.monotonic() - start


def details(cases: list[Case]) -> str:
    """Every planted or flagged episode whose flags are not what was planted, one a line."""
    out = []
    for case in cases:
        for slot in sorted(set(case.flags) | set(case.truth)):
            have, want = case.flags.get(slot, set()), case.truth.get(slot, set())
            if (want - have) or (have - case.accepted.get(slot, set())):
                out.append(
                    f"{case.schema} {case.level or 'clean'} {slot}: flagged {sorted(have)}, planted {sorted(want)}"
                )
    return "\n".join(out)


def write_doc(text: str, path: str = DOC) -> None:
    """Put the generated table between the markers of docs/qa_evaluation.md."""
    begin, end = "<!-- qa_eval:begin -->", "<!-- qa_eval:end -->"
    with open(path) as f:
        doc = f.read()
    head, rest = doc.split(begin, 1)
    tail = rest.split(end, 1)[1]
    files.write_bytes_atomically(path, (head + begin + "\n" + text + end + tail).encode())


def main(argv: list[str]) -> int:
    """The command line (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", action="store_true", help="the test's size; print only")
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--side", type=int, default=96)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    schemas = SMALL_SCHEMAS if args.small else SCHEMAS
    with tempfile.TemporaryDirectory(prefix="qa_eval_") as base:
        result, cases, seconds = run(base, schemas, args.episodes, args.side, args.seed)
    text = table(result, cases, seconds)
    print(text)
    print(details(cases))
    if not args.small:
        write_doc(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
