"""The 25 datasets of Octo's mixture: each generated sample converts into the standard schema
and plain `tfds.builder_from_directory` reads it."""

import numpy as np
import pytest

from oxe_pipeline import convert
from oxe_pipeline.io import catalog
from oxe_pipeline.synth import samples
from standardizers import registry

OCTO_25 = sorted(n for n in catalog.names() if catalog.get(n)["in_octo_mix"])
STEP_KEYS = {
    "observation",
    "action",
    "language_instruction",
    "is_first",
    "is_last",
    "is_terminal",
    "reward",
    "discount",
}


def test_there_are_25():
    assert len(OCTO_25) == 25


@pytest.mark.parametrize("name", OCTO_25)
def test_sample_converts_and_plain_tfds_reads_it(name, tmp_path):
    import tensorflow as tf

    tf.config.set_visible_devices([], "GPU")
    import tensorflow_datasets as tfds

    splits = list(catalog.get(name)["splits"]) or ["train", "val"]
    episodes = {s: 2 if s == "train" else 1 for s in splits}
    src = samples.generate_dataset(name, str(tmp_path / "raw"), episodes=episodes)
    std = registry.get(name)
    result = convert.convert(
        std, src, str(tmp_path / "std"), convert.ConvertOptions(progress=False)
    )
    # kuka's filter reads its top-level `success`: the sample's failed grasps (every third
    # episode, from index 1) are left out and counted
    failed = {s: len(range(1, n, 3)) if std.keep_episode_if else 0 for s, n in episodes.items()}
    assert result.episodes == {s: n - failed[s] for s, n in episodes.items()}
    assert {s: n for s, n in result.num_filtered.items() if n} == {
        s: n for s, n in failed.items() if n
    }
    if name == "kuka":
        assert result.filter_field == "success" and sum(result.num_filtered.values()) == 1

    builder = tfds.builder_from_directory(result.path)
    assert set(builder.info.splits) == set(splits)
    features = builder.info.features
    assert set(features["steps"].keys()) == STEP_KEYS
    assert features["steps"]["observation"]["image_primary"].shape == (256, 256, 3)
    assert features["steps"]["observation"]["image_wrist"].shape == (128, 128, 3)
    assert features["steps"]["action"].shape == (7,)
    for ep in builder.as_dataset(split="train"):
        meta = {k: v.numpy() for k, v in ep["episode_metadata"].items()}
        assert meta["source_dataset"].decode() == name
        assert bool(meta["has_image_primary"]) == (std.cameras.primary is not None)
        assert bool(meta["has_image_wrist"]) == (std.cameras.wrist is not None)
        assert bool(meta["has_language"]) == (std.language is not None)
        steps = list(ep["steps"].as_numpy_iterator())
        action = np.stack([s["action"] for s in steps])
        assert action.dtype == np.float32 and np.isfinite(action).all()
        assert ((action[:, 6] >= 0) & (action[:, 6] <= 1)).all()
        assert steps[0]["is_first"] and steps[-1]["is_last"]
        assert steps[0]["observation"]["image_primary"].shape == (256, 256, 3)
        if not meta["has_image_wrist"]:
            assert steps[0]["observation"]["image_wrist"].max() == 0  # padding is black


def _facts_table() -> dict[str, dict[str, str]]:
    """Rows of the magic-soup table in shared/reference/oxe_standardization_facts.md (Octo's
    configs, read independently of our registry): dataset -> {primary, secondary, wrist,
    language}."""
    import os

    from oxe_pipeline.core import paths

    base = paths.shared_dir()
    path = os.path.join(base or "", "reference", "oxe_standardization_facts.md")
    if base is None or not os.path.exists(path):
        pytest.skip("../shared/reference/oxe_standardization_facts.md is not on this machine")
    rows = {}
    for line in open(path, encoding="utf-8"):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 10 and cells[0].isdigit():
            name = cells[1].split(" ")[0]
            rows[name] = dict(zip(("primary", "secondary", "wrist"), cells[2:5], strict=True))
            rows[name]["language"] = cells[9]
    return rows


def _camera_key(cell: str) -> str | None:
    return None if cell.startswith(("–", "**–")) else f"observation/{cell}"


def _language_key(cell: str) -> str | None:
    if "blanked" in cell:
        return None
    if cell.startswith("observation."):
        return "observation/" + cell.split(":")[0].removeprefix("observation.")
    return "language_instruction"  # "raw" / "step-level language_instruction (raw)"


def test_cameras_and_language_match_octos_published_configs():
    facts = _facts_table()
    assert sorted(facts) == OCTO_25
    for name, row in facts.items():
        std = registry.get(name)
        for role in ("primary", "wrist"):
            assert getattr(std.cameras, role) == _camera_key(row[role]), (name, role)
        if std.cameras.secondary is not None:
            assert std.cameras.secondary == _camera_key(row["secondary"]), name
        assert std.language_key == _language_key(row["language"]), name
