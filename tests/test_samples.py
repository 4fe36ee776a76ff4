"""The schema-faithful sample generator."""

import hashlib
import os

import numpy as np
import pytest

from oxe_pipeline.io import catalog, rlds
from oxe_pipeline.synth import samples
from standardizers import registry


def _digest(path):
    h = hashlib.sha256()
    for name in sorted(os.listdir(path)):
        if ".tfrecord-" in name:
            h.update(open(os.path.join(path, name), "rb").read())
    return h.hexdigest()


def test_deterministic_by_seed(tmp_path):
    a = samples.generate_dataset(
        "bridge_dataset", str(tmp_path / "a"), episodes={"train": 2}, seed=3
    )
    b = samples.generate_dataset(
        "bridge_dataset", str(tmp_path / "b"), episodes={"train": 2}, seed=3
    )
    c = samples.generate_dataset(
        "bridge_dataset", str(tmp_path / "c"), episodes={"train": 2}, seed=4
    )
    assert _digest(a) == _digest(b) != _digest(c)


def test_features_are_exactly_the_catalog_spec(generated_bridge):
    src = rlds.open_source(generated_bridge)
    got = {f"steps/{p}": s for p, s in src.step_specs().items()}
    got.update(src.episode_specs())
    want = catalog.feature_spec("bridge_dataset")
    assert set(got) == set(want)
    for path, spec in want.items():
        assert got[path].dtype == spec["dtype"], path
        assert list(got[path].shape) == spec["shape"], path
        if spec["class"] == "Image":
            assert got[path].cls == "Image" and got[path].encoding == "jpeg", path


def test_standardizing_a_sample_returns_the_canonical_scene(generated_bridge):
    src = rlds.open_source(generated_bridge)
    parser = rlds.EpisodeParser(src.features)
    std = registry.get("bridge_dataset")
    canon = samples.canonical_episodes("bridge_dataset", split="train", count=4)
    for record, c in zip(rlds.read_records(src.shards["train"][0].path), canon, strict=True):
        raw = parser.parse(record)
        out = std.standardize(raw)
        np.testing.assert_allclose(out["action"], c.action[:-1], atol=1e-5)
        assert out["language"][0] == c.instruction
        # the raw gripper is continuous (bridge's own convention), not already 0/1
        assert not set(np.unique(raw["steps"]["action"][:, 6])) <= {0.0, 1.0}


def test_scene_is_learnable_gripper_closes_at_the_target():
    from oxe_pipeline.synth import scene

    ep = scene.make_episode(np.random.default_rng(1), 30)
    closed = np.nonzero(ep.action[:, 6] == 0)[0]
    assert closed.size and (np.diff(closed) == 1).all()  # closes once and stays closed
    target_xy = ep.blocks[ep.target][1]
    assert np.linalg.norm(ep.pose[closed[0], :2] - target_xy) < 0.06


@pytest.mark.parametrize("name", catalog.names())
def test_every_catalog_dataset_gets_a_faithful_sample(name, tmp_path):
    path = samples.generate_dataset(name, str(tmp_path), episodes={"train": 1}, length=(4, 5))
    src = rlds.open_source(path)
    got = {f"steps/{p}": s for p, s in src.step_specs().items()}
    got.update(src.episode_specs())
    spec = catalog.feature_spec(name)
    for path_, want in spec.items():
        if want.get("shape") is None:
            continue  # partial spec: the generator's documented choice
        assert path_ in got, path_
        assert list(got[path_].shape) == want["shape"], path_
        if want.get("dtype"):
            assert got[path_].dtype == want["dtype"], path_
    # episode-level features in the dataset's own layout: an `episode_metadata` dict for the
    # RLDS builder template, the top level of the episode (beside `steps`) for the others
    episode = set(src.episode_specs())
    assert episode == {p for p in spec if not p.startswith("steps/")}
    top = set(src.features.keys()) - {"steps"}
    layout = catalog.get(name)["episode_layout"]
    if layout == "episode_metadata":
        assert top == {"episode_metadata"} and "episode_metadata/file_path" in episode
    elif layout == "top_level":
        assert top and "episode_metadata" not in top, top
    else:
        assert layout is None and not top and not episode


# The audit of the 70 catalog datasets (shared/data/oxe_catalog/oxe_feature_specs.json): 18 were
# built with the RLDS builder template (their episode features include file_path), 3 keep their
# episode features at the top level, 49 list none.
TOP_LEVEL_EPISODE_FEATURES = {
    "kuka": {"success"},
    "language_table": {"episode_id"},
    "fractal20220817_data": {
        *(f"aspects/{k}" for k in ("already_success", "feasible", "has_aspects", "success")),
        "aspects/undesirable",
        *(
            f"attributes/{k}{suffix}"
            for k in ("collection_mode", "data_type", "env", "location", "objects_family")
            for suffix in ("", "_name")
        ),
        "attributes/task_family",
        "attributes/task_family_name",
    },
}


def test_each_catalog_dataset_has_its_real_episode_layout():
    layouts = {n: catalog.get(n)["episode_layout"] for n in catalog.names()}
    top = {n for n, layout in layouts.items() if layout == "top_level"}
    template = {n for n, layout in layouts.items() if layout == "episode_metadata"}
    assert len(layouts) == 70 and (len(template), len(top)) == (18, 3)
    assert top == set(TOP_LEVEL_EPISODE_FEATURES) and "bridge_dataset" in template
    for name in catalog.names():
        episode = {p for p in catalog.feature_spec(name) if not p.startswith("steps/")}
        if name in top:
            assert episode == TOP_LEVEL_EPISODE_FEATURES[name], name
        elif name in template:
            assert "episode_metadata/file_path" in episode, name
            assert all(p.startswith("episode_metadata/") for p in episode), name
        else:
            assert not episode, name
    assert catalog.episode_layout(["success"]) == "top_level"
    assert catalog.episode_layout(["file_path", "success"]) == "episode_metadata"
    assert catalog.episode_layout([]) is None


def test_kuka_sample_keeps_success_at_the_top_level_and_some_grasps_fail(tmp_path):
    path = samples.generate_dataset("kuka", str(tmp_path), episodes={"train": 5}, length=(4, 5))
    src = rlds.open_source(path)
    assert set(src.features.keys()) == {"steps", "success"}
    parser = rlds.EpisodeParser(src.features)
    meta = [
        parser.parse(r)["episode_metadata"] for r in rlds.read_records(src.shards["train"][0].path)
    ]
    assert [bool(m["success"]) for m in meta] == [True, False, True, True, False]
    flat, _ = samples.raw_episode("kuka")
    assert set(flat["episode_metadata"]) == {"success"}  # the parser's form, same paths


def test_same_bytes_in_another_process(tmp_path):
    import subprocess
    import sys

    code = "import sys; from oxe_pipeline.synth import samples; samples.generate_dataset('taco_play', sys.argv[1], episodes={'train': 2}, length=(4, 5))"
    for d in ("a", "b"):
        subprocess.run([sys.executable, "-c", code, str(tmp_path / d)], check=True)
    assert _digest(str(tmp_path / "a" / "taco_play" / "0.1.0")) == _digest(
        str(tmp_path / "b" / "taco_play" / "0.1.0")
    )
