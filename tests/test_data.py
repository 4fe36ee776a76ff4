"""octo_train/data.py: the validation set fails loudly on anything but a mixture without
held-out episodes."""

from __future__ import annotations

import pytest

from octo_train import data
from octo_train.config import TrainConfig
from oxe_pipeline.stream import manifest as manifest_lib
from oxe_pipeline.stream.episodes import NoEpisodesError


class _Failing:
    """A Stream stand-in that fails to open with ``error``."""

    def __init__(self, error: BaseException):
        self.error = error

    def __call__(self, *args, **kwargs):
        raise self.error


@pytest.fixture()
def m(mixed_manifest):
    return manifest_lib.load_manifest(mixed_manifest)


def test_no_held_out_episodes_means_no_validation(m, monkeypatch, capsys):
    monkeypatch.setattr(data, "Stream", _Failing(NoEpisodesError("d: no val episodes")))
    assert data.validation_batches(m, None, None, TrainConfig(), {}) == []
    assert "no validation: d: no val episodes" in capsys.readouterr().out


def test_a_dataset_gone_from_its_path_is_raised_not_trained_through(m, tmp_path):
    """A real stream over a manifest whose dataset folder has gone: the error reaches the
    caller (it was printed as "no validation" and training went on)."""
    import copy
    import shutil

    m = copy.deepcopy(m)
    moved = tmp_path / "gone"
    shutil.copytree(m["datasets"][0]["path"], moved)
    m["datasets"][0]["path"] = str(moved)
    shutil.rmtree(moved)
    with pytest.raises(Exception) as err:
        data.validation_batches(m, None, None, TrainConfig(), {})
    assert not isinstance(err.value, NoEpisodesError) and "gone" in str(err.value)


@pytest.mark.parametrize("error", [ValueError("a bug"), KeyError("field")])
def test_a_bug_while_building_it_is_raised(m, monkeypatch, error):
    monkeypatch.setattr(data, "Stream", _Failing(error))
    with pytest.raises(type(error)):
        data.validation_batches(m, None, None, TrainConfig(), {})
