"""The learner's learning-rate schedules (octo_train/learner.py): the report's warmup then
inverse square root, and the cosine decay to 0 for short runs."""

import numpy as np
import pytest

from octo_train.config import TrainConfig
from octo_train.learner import learning_rate, schedule_of


def _curve(cfg: TrainConfig) -> np.ndarray:
    return np.asarray(schedule_of(cfg)(np.arange(cfg.steps)))


@pytest.mark.parametrize("schedule", ["rsqrt", "cosine"])
def test_warmup_rises_linearly_to_the_peak(schedule):
    cfg = TrainConfig(steps=200, learning_rate=1e-3, warmup_steps=20, lr_schedule=schedule)
    lr = _curve(cfg)
    np.testing.assert_allclose(lr[:20], 1e-3 * np.arange(1, 21) / 20, rtol=1e-5)
    assert lr.max() == pytest.approx(1e-3, rel=1e-5)
    assert np.all(np.diff(lr[19:]) <= 1e-12)  # then only decays


def test_rsqrt_is_the_reports_inverse_square_root():
    lr = _curve(TrainConfig(steps=400, learning_rate=3e-4, warmup_steps=100))
    np.testing.assert_allclose(lr[399], 3e-4 * np.sqrt(100 / 400), rtol=1e-5)


def test_cosine_halves_at_midway_and_ends_at_zero():
    cfg = TrainConfig(steps=220, learning_rate=2e-3, warmup_steps=20, lr_schedule="cosine")
    lr = _curve(cfg)
    assert lr[119] == pytest.approx(1e-3, rel=1e-3)  # half way through the decay
    assert lr[-1] < 2e-3 * 1e-3 and lr[-1] >= 0.0
    # past the last step (a resumed run that was given more) it stays at 0, never negative
    assert float(learning_rate(500, 2e-3, 20, "cosine", 220)) == 0.0


def test_an_unknown_schedule_is_refused():
    with pytest.raises(ValueError, match="lr_schedule 'linear'"):
        TrainConfig(lr_schedule="linear")
