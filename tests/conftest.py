"""Shared fixtures: generated samples (the project's own generator) and the real Bridge sample."""

from __future__ import annotations

import os
import shutil

import pytest

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")
# XLA's CPU backend at optimization level 0 compiles 3x faster; tests run tiny models
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")

from oxe_pipeline.core import paths


@pytest.fixture(scope="session")
def real_bridge() -> str:
    """Path of the real BridgeData V2 RLDS sample; skips when ../shared is absent."""
    path = paths.real_bridge_sample()
    if path is None:
        pytest.skip(
            "the real Bridge sample (../shared/data/bridge_dataset/1.0.0) is not on this machine"
        )
    return path


@pytest.fixture(scope="session")
def session_dir(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("session"))


@pytest.fixture(scope="session")
def converted_real_bridge(real_bridge, session_dir) -> str:
    """The real Bridge sample converted once per session with default options."""
    from oxe_pipeline import convert
    from standardizers import registry

    out = os.path.join(session_dir, "bridge_std")
    result = convert.convert(
        registry.get("bridge_dataset"), real_bridge, out, convert.ConvertOptions(progress=False)
    )
    return result.path


@pytest.fixture(scope="session")
def generated_bridge(session_dir) -> str:
    """A generated raw bridge_dataset sample (4 train, 2 val episodes)."""
    from oxe_pipeline.synth import samples

    return samples.generate_dataset(
        "bridge_dataset", os.path.join(session_dir, "raw"), episodes={"train": 4, "val": 2}
    )


@pytest.fixture()
def copy_of(tmp_path):
    """Copy a dataset directory into tmp_path (so a test may damage it)."""

    def _copy(src: str) -> str:
        dst = os.path.join(
            tmp_path, "copy", os.path.basename(os.path.dirname(src)), os.path.basename(src)
        )
        shutil.copytree(src, dst)
        return dst

    return _copy


@pytest.fixture(scope="session")
def mixed_data_dir(session_dir) -> str:
    """A data dir of three converted generated datasets of very different sizes and
    conventions (small 64x64 / 32x32 images to keep the tests fast)."""
    from oxe_pipeline import convert
    from oxe_pipeline.synth import samples
    from standardizers import registry

    data_dir = os.path.join(session_dir, "mixed_std")
    raw = os.path.join(session_dir, "mixed_raw")
    opts = convert.ConvertOptions(progress=False, image_size=(64, 64), wrist_size=(32, 32))
    for name, n in (("bridge_dataset", 12), ("taco_play", 3), ("fractal20220817_data", 30)):
        episodes = {"train": n, "val": 2} if name == "bridge_dataset" else {"train": n}
        src = samples.generate_dataset(name, raw, episodes=episodes, length=(16, 30))
        convert.convert(registry.get(name), src, data_dir, opts)
    return data_dir


@pytest.fixture(scope="session")
def mixed_manifest(mixed_data_dir, session_dir) -> str:
    """A manifest over ``mixed_data_dir`` with size balancing (taco doubled as 'diverse')."""
    from oxe_pipeline.stream import manifest

    mix = os.path.join(session_dir, "mix.toml")
    with open(mix, "w") as f:
        f.write(
            'name = "test_mix"\nrules = ["require_eef_delta"]\n'
            '[[datasets]]\nname = "bridge_dataset"\n'
            '[[datasets]]\nname = "taco_play"\ndiverse = true\n'
            '[[datasets]]\nname = "fractal20220817_data"\n'
            '[[datasets]]\nname = "kuka"\n'
            "[stream]\nshuffle_buffer = 300\nbatch_size = 4\nimage_sizes = {primary = [64, 64], wrist = [32, 32]}\n"
        )
    path = os.path.join(session_dir, "manifest.json")
    # kuka is named and not converted: left out on purpose (allow_missing)
    m = manifest.build_manifest(mix, mixed_data_dir, allow_missing=True)
    manifest.write_manifest(m, path)
    return path
