"""QA masks (oxe_pipeline/stream/qa_masks.py): a mixture's `exclude_qa` and `trim_idle` carried
into the manifest as episode masks, honoured by the stream, reported by `oxe mix build`; the
data is never rewritten and the held-out part stays whole."""

import json
import os

import numpy as np
import pytest
from click.testing import CliRunner

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.io import rlds
from oxe_pipeline.stats import qa
from oxe_pipeline.stream import manifest, qa_masks
from oxe_pipeline.stream.episodes import DatasetFrames, EpisodeIndex

DUPLICATE, IDLE_ALL, TRIMMED = 1, 7, 5


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Two converted datasets; fractal gets a QA document (written as `oxe qa` writes it) with
    a duplicate (episode 1), an episode idle from start to end (7) and one idle stretch (5)."""
    from oxe_pipeline import convert
    from oxe_pipeline.synth import samples
    from standardizers import registry

    base = tmp_path_factory.mktemp("qa_masks")
    data_dir = str(base / "std")
    opts = convert.ConvertOptions(progress=False, image_size=(32, 32), wrist_size=(16, 16))
    paths = {}
    for name, n in (("bridge_dataset", 6), ("fractal20220817_data", 10)):
        src = samples.generate_dataset(
            name, str(base / "raw"), episodes={"train": n}, length=(12, 16)
        )
        paths[name] = convert.convert(registry.get(name), src, data_dir, opts).path
    frac = paths["fractal20220817_data"]
    lengths = [len(ep["steps"]["action"]) for ep in rlds.iter_episodes(frac, "train")]
    episodes = []
    for i, n in enumerate(lengths):
        flags, idle = [], []
        if i == DUPLICATE:
            flags, dup = ["duplicate"], "fractal20220817_data/train/0"
        if i == IDLE_ALL:
            flags, idle = ["idle"], [[0, n]]
        if i == TRIMMED:
            flags, idle = ["idle"], [[2, 6]]
        episodes.append(
            {"split": "train", "index": i, "num_steps": n, "flags": flags, "idle_steps": idle}
            | {"duplicate_of": dup if i == DUPLICATE else None}
        )
    doc = {
        "qa_version": qa.QA_VERSION,
        "dataset": "fractal20220817_data",
        "fingerprint": qa.qa_fingerprint(frac),
        "thresholds": {},
        "summary": {},
        "episodes": episodes,
    }
    with open(os.path.join(frac, qa.QA_FILE), "w") as f:
        json.dump(doc, f)
    with open(os.path.join(paths["bridge_dataset"], qa.QA_FILE), "w") as f:
        bridge = [
            len(ep["steps"]["action"])
            for ep in rlds.iter_episodes(paths["bridge_dataset"], "train")
        ]
        clean = [
            {
                "split": "train",
                "index": i,
                "num_steps": n,
                "flags": [],
                "idle_steps": [],
                "duplicate_of": None,
            }
            for i, n in enumerate(bridge)
        ]
        json.dump(
            {
                **doc,
                "dataset": "bridge_dataset",
                "fingerprint": qa.qa_fingerprint(paths["bridge_dataset"]),
                "episodes": clean,
            },
            f,
        )
    return data_dir, paths, lengths, base


def _mixture(base, filters: str) -> str:
    path = base / f"mix_{abs(hash(filters))}.toml"
    path.write_text(
        'name = "masked"\n'
        f"[filters]\n{filters}\n"
        '[[datasets]]\nname = "bridge_dataset"\n[[datasets]]\nname = "fractal20220817_data"\n'
        "[stream]\nshuffle_buffer = 50\nbatch_size = 4\nholdout_fraction = 0.2\n"
        "image_sizes = {primary = [32, 32], wrist = [16, 16]}\n"
    )
    return str(path)


def test_manifest_carries_masks_and_counts_what_they_remove(data):
    data_dir, paths, lengths, base = data
    plain = manifest.build_manifest(_mixture(base, ""), data_dir)
    m = manifest.build_manifest(
        _mixture(base, 'exclude_qa = ["duplicate"]\ntrim_idle = true'), data_dir
    )
    frac = next(d for d in m["datasets"] if d["name"] == "fractal20220817_data")
    q = frac["qa"]
    assert q["excluded"] == {"train": [DUPLICATE, IDLE_ALL]}  # idle from start to end: left out
    assert q["trim"] == {"train": {str(TRIMMED): [[2, 6]]}}
    r = q["removed"]
    assert r["episodes"] == 2 and r["frames"] == lengths[DUPLICATE] + lengths[IDLE_ALL]
    assert r["by_filter"]["duplicate"] == {"episodes": 1, "frames": lengths[DUPLICATE]}
    assert r["by_filter"]["idle"]["episodes"] == 1 and r["trimmed_frames"] == 4
    kept = 1 - (lengths[DUPLICATE] + lengths[IDLE_ALL] + 4) / sum(lengths)
    assert q["kept_fraction"] == pytest.approx(kept)
    # size balancing: fractal's share shrinks with the frames taken out
    share = {d["name"]: d["weight"] for d in plain["datasets"]}
    now = {d["name"]: d["weight"] for d in m["datasets"]}
    assert now["fractal20220817_data"] < share["fractal20220817_data"]
    assert sum(now.values()) == pytest.approx(1.0)


def test_stream_honours_the_masks_and_keeps_the_held_out_part(data):
    data_dir, paths, lengths, base = data
    m = manifest.build_manifest(
        _mixture(base, 'exclude_qa = ["duplicate"]\ntrim_idle = true'), data_dir
    )
    entry = next(d for d in m["datasets"] if d["name"] == "fractal20220817_data")
    settings = manifest.settings_of(m)
    plain = EpisodeIndex(entry["path"], "train", settings)
    masked = EpisodeIndex(entry["path"], "train", settings, qa=entry["qa"])
    assert set(plain.positions) - set(masked.positions) == {DUPLICATE, IDLE_ALL} & set(
        plain.positions
    )
    assert not {DUPLICATE, IDLE_ALL} & set(masked.positions)
    val_plain = EpisodeIndex(entry["path"], "val", settings)
    val_masked = EpisodeIndex(entry["path"], "val", settings, qa=entry["qa"])
    assert val_plain.entries == val_masked.entries  # evaluation episodes are never masked
    frames = DatasetFrames(masked, entry, 0, settings, m["action_dim"], m["proprio_dim"], seed=0)
    pos = masked.positions.index(TRIMMED)
    prep = frames._prepare(masked.read(pos), pos)
    assert prep["length"] == lengths[TRIMMED] - 4
    seen = {masked.positions[frames.next()["ref"][1]] for _ in range(400)}
    assert seen == set(masked.positions)  # every kept episode is streamed, no excluded one


def test_keep_steps_drops_exactly_the_ranges():
    keep = qa_masks.keep_steps(10, [(2, 4), (8, 20)])
    assert np.flatnonzero(~keep).tolist() == [2, 3, 8, 9]
    steps = {
        "action": np.arange(10)[:, None],
        "language_instruction": np.array(list("abcdefghij"), object),
    }
    out = qa_masks.trim_steps(steps, [(0, 3)])
    assert (
        out["action"][:, 0].tolist() == list(range(3, 10)) and out["language_instruction"][0] == "d"
    )


def test_a_dataset_without_qa_table_is_a_clear_error(data, tmp_path):
    data_dir, paths, _, base = data
    os.rename(os.path.join(paths["bridge_dataset"], qa.QA_FILE), tmp_path / "moved.json")
    try:
        with pytest.raises(OxeError, match="bridge_dataset.*oxe qa"):
            manifest.build_manifest(_mixture(base, 'exclude_qa = ["idle"]'), data_dir)
    finally:
        os.rename(tmp_path / "moved.json", os.path.join(paths["bridge_dataset"], qa.QA_FILE))


def test_mix_build_reports_what_each_filter_removed(data):
    from oxe_pipeline.app.cli import main

    data_dir, paths, lengths, base = data
    mix = _mixture(base, 'exclude_qa = ["duplicate", "idle"]')
    out = str(base / "m.json")
    r = CliRunner().invoke(main, ["mix", "build", mix, "--data-dir", data_dir, "--out", out])
    assert r.exit_code == 0, r.output
    assert "QA filters on fractal20220817_data: 3 episodes" in r.output
    assert "duplicate" in r.output and "idle" in r.output
    r = CliRunner().invoke(
        main, ["mix", "build", mix, "--data-dir", data_dir, "--out", out, "--json"]
    )
    frac = next(d for d in json.loads(r.output)["datasets"] if d["name"] == "fractal20220817_data")
    assert frac["qa_removed"]["episodes"] == 3
