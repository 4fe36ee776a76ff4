"""What the reliability tests share: the dataset they break, the contract a clean failure keeps
(exit code 2, a message naming dataset, split, episode and field, nothing published, the source
untouched), and the conversion they run."""

import hashlib
import os

from oxe_cli import oxe

from oxe_pipeline.synth import samples

BRIDGE = "bridge_dataset"


def tree_digest(path: str) -> str:
    h = hashlib.sha256()
    for root, _, files in sorted(os.walk(path)):
        for name in sorted(files):
            h.update(name.encode())
            with open(os.path.join(root, name), "rb") as f:
                h.update(f.read())
    return h.hexdigest()


def assert_nothing_published(data_dir: str, name: str = BRIDGE) -> None:
    base = os.path.join(data_dir, name)
    if not os.path.isdir(base):
        return
    visible = [d for d in os.listdir(base) if not d.startswith(".")]
    assert visible == [], f"half-written output visible: {visible}"


def assert_clean_failure(out, tmp_path, src, before, *, episode=None, field=None, split="train"):
    """The corpus contract: exit code 2, a message naming dataset, split, episode and field,
    nothing published, the source untouched."""
    err = out.stderr
    assert out.returncode == 2, err
    assert f"dataset '{BRIDGE}'" in err and f"split '{split}'" in err, err
    if episode is not None:
        assert f"episode {episode}" in err, err
    if field is not None:
        assert f"field '{field}'" in err, err
    assert_nothing_published(str(tmp_path / "out"))
    assert tree_digest(src) == before, "the source was modified"


def convert_args(src, out, *extra) -> list[str]:
    """The arguments of ``oxe convert`` of the bridge source ``src`` into ``out``, no progress bar."""
    return ["convert", BRIDGE, "--src", str(src), "--out", str(out), "--no-progress", *extra]


def convert_cli(src, out, *extra):
    return oxe(*convert_args(src, out, *extra))


def make_source(tmp_path, mutate=None, name=BRIDGE, episodes=4, length=(8, 10)):
    return samples.generate_dataset(
        name, str(tmp_path / "raw"), episodes={"train": episodes}, length=length, mutate=mutate
    )


def shard_of(src: str) -> str:
    return os.path.join(src, next(f for f in sorted(os.listdir(src)) if ".tfrecord-" in f))
