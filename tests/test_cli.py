"""The `oxe` command line: exit codes and messages."""

import time

import pytest
from oxe_cli import oxe


def test_help_is_instant():
    t = time.time()
    out = oxe("--help", check=True)
    assert "convert" in out.stdout and time.time() - t < 5


def test_unknown_dataset(tmp_path):
    out = oxe("convert", "bridge_datset", "--src", str(tmp_path), "--out", str(tmp_path))
    assert out.returncode == 2
    assert (
        "unknown dataset 'bridge_datset'" in out.stderr
        and "did you mean bridge_dataset" in out.stderr
    )


def test_src_not_a_tfds_dir(tmp_path):
    (tmp_path / "1.0.0").mkdir()
    out = oxe("convert", "bridge_dataset", "--src", str(tmp_path), "--out", str(tmp_path / "o"))
    assert (
        out.returncode == 2
        and "not a TFDS dataset directory" in out.stderr
        and "1.0.0" in out.stderr
    )


@pytest.mark.parametrize(
    ("size", "says"),
    [("0", "at least 8x8"), ("4x64", "at least 8x8"), ("abc", "use N or HxW"), ("9x", "N or HxW")],
)
def test_bad_image_size(generated_bridge, tmp_path, size, says):
    """A real source, so only the size check can refuse it: exit 2 naming the option and
    the rule, and nothing written."""
    out = oxe(
        "convert",
        "bridge_dataset",
        "--src",
        generated_bridge,
        "--out",
        str(tmp_path / "out"),
        "--image-size",
        size,
    )
    assert out.returncode == 2 and "--image-size" in out.stderr and says in out.stderr
    assert not (tmp_path / "out").exists()


def test_generate_then_convert(tmp_path):
    oxe(
        "generate",
        "bridge_dataset",
        "--out",
        str(tmp_path / "raw"),
        "--train",
        "2",
        "--val",
        "1",
        check=True,
    )
    out = oxe(
        "convert",
        "bridge_dataset",
        "--src",
        str(tmp_path / "raw/bridge_dataset/1.0.0"),
        "--out",
        str(tmp_path / "std"),
        "--no-progress",
        check=True,
    )
    assert "train:      2 episodes" in out.stdout and "val:      1 episodes" in out.stdout
