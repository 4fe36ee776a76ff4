"""Gripper rules: how a dataset's raw gripper signal becomes ABSOLUTE, 1 = open, 0 = closed.

Each rule is a small pure function ``raw [T] -> absolute [T]`` registered under a name that
standardizers (and user spec files) cite. Each also has an inverse ``absolute [T] -> raw [T]``
that writes an absolute open/closed sequence in that raw convention; the sample generator uses it
to produce faithful raw data, and tests check ``rule(inverse(g)) == g``.

Semantics follow Octo's data utilities (octo/data/utils/data_utils.py, see
shared/reference/oxe_standardization_facts.md), with the differences stated per rule.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from oxe_pipeline.core.schema import GRIPPER_CLOSED, GRIPPER_OPEN

OPEN, CLOSED = GRIPPER_OPEN, GRIPPER_CLOSED  # the standard schema's absolute values


@dataclasses.dataclass(frozen=True)
class GripperRule:
    """A named raw -> absolute gripper conversion, its inverse, and what it means."""

    name: str
    apply: Callable[[np.ndarray], np.ndarray]
    inverse: Callable[[np.ndarray, np.random.Generator], np.ndarray]
    meaning: str
    binary: bool  # output is exactly {0, 1}
    needs_source: bool = True


def _forward_fill(values: np.ndarray, initial: float) -> np.ndarray:
    """Replace NaNs by the last non-NaN value before them (``initial`` before the first)."""
    out = np.empty_like(values)
    last = initial
    for i, v in enumerate(values):
        if not np.isnan(v):
            last = v
        out[i] = last
    return out


def rel2abs(raw: np.ndarray) -> np.ndarray:
    """Relative commands (+1 close, -1 open, |a| <= 0.1 no change) -> absolute 0/1.

    The state before the first command is the opposite of that command (open if none), as in
    Octo's ``rel2abs_gripper_actions`` (used for fractal, kuka, jaco_play, nyu_door, ur5).
    """
    raw = np.asarray(raw, dtype=np.float64)
    command = np.where(raw > 0.1, CLOSED, np.where(raw < -0.1, OPEN, np.nan))
    decided = command[~np.isnan(command)]
    initial = (1.0 - decided[0]) if decided.size else OPEN
    return _forward_fill(command, initial)


def _rel2abs_inverse(absolute: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    g = np.asarray(absolute, dtype=np.float64)
    raw = np.zeros_like(g)
    prev = OPEN
    for i, v in enumerate(g):
        if v != prev or (i == 0 and v == CLOSED):
            raw[i] = 1.0 if v == CLOSED else -1.0
        prev = v
    return raw


def binarize(raw: np.ndarray, open_above: float = 0.95, closed_below: float = 0.05) -> np.ndarray:
    """Continuous gripper position (1 open) -> 0/1 (bridge_dataset).

    Values > 0.95 are open, < 0.05 closed; a value in between takes the next decisive value (the
    gripper is on its way there), as Octo's ``binarize_gripper_actions``. Differs from Octo at the
    end of an episode: trailing in-between values take the last decisive value before them
    (Octo keeps the raw value, which leaves non-binary grippers); an episode with no decisive
    value at all is thresholded at 0.5.
    """
    raw = np.asarray(raw, dtype=np.float64)
    decisive = np.where(raw > open_above, OPEN, np.where(raw < closed_below, CLOSED, np.nan))
    if np.all(np.isnan(decisive)):
        return (raw >= 0.5).astype(np.float64)
    # look ahead: fill from the next decisive value ...
    backward = _forward_fill(decisive[::-1], np.nan)[::-1]
    # ... and where none follows, from the last one before
    forward = _forward_fill(decisive, np.nan)
    return np.where(np.isnan(backward), forward, backward)


def _binarize_inverse(absolute: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    g = np.asarray(absolute, dtype=np.float64)
    raw = np.where(g > 0.5, rng.uniform(0.96, 1.02, g.shape), rng.uniform(-0.01, 0.04, g.shape))
    # a moving gripper passes through an in-between position on its first step towards the
    # new state (binarize fills it from the next decisive value)
    changes = np.nonzero(np.diff(g) != 0)[0] + 1
    for c in changes:
        if c + 1 < len(g) and g[c + 1] == g[c]:
            raw[c] = rng.uniform(0.2, 0.8)
    return raw


def clip01(raw: np.ndarray) -> np.ndarray:
    """Raw -1..+1 with +1 = open (taco_play, nyu_franka_play) -> clipped to [0, 1]."""
    return np.clip(np.asarray(raw, dtype=np.float64), 0.0, 1.0)


def invert(raw: np.ndarray) -> np.ndarray:
    """Raw 1 = closed, 0 = open (stanford_hydra, dlr_edan) -> 1 - raw."""
    return 1.0 - np.asarray(raw, dtype=np.float64)


def clip_invert(raw: np.ndarray) -> np.ndarray:
    """Raw +1 = closed, -1 or 0 = open (roboturk, viola, austin_*, furniture_bench, mutex) ->
    1 - clip(raw, 0, 1)."""
    return 1.0 - clip01(raw)


def as_is(raw: np.ndarray) -> np.ndarray:
    """Raw already absolute with 1 = open (ucsd_kitchen, iamlab, cmu_stretch): unchanged."""
    return np.asarray(raw, dtype=np.float64)


def bool_open(raw: np.ndarray) -> np.ndarray:
    """Boolean "gripper is open" (toto's open_gripper) -> float."""
    return np.asarray(raw).astype(np.float64)


def bool_closed(raw: np.ndarray) -> np.ndarray:
    """Boolean or 0/1 "close the gripper" (bc_z's future/target_close) -> 1 - float."""
    return 1.0 - (np.asarray(raw).astype(np.float64) > 0.5)


def _constant(value: float) -> Callable[[np.ndarray], np.ndarray]:
    def rule(raw: np.ndarray) -> np.ndarray:
        return np.full(np.shape(raw)[:1], value, dtype=np.float64)

    return rule


def _ident_inverse(absolute, rng):
    return np.asarray(absolute, dtype=np.float64)


RULES: dict[str, GripperRule] = {
    r.name: r
    for r in [
        GripperRule(
            "rel2abs", rel2abs, _rel2abs_inverse, "relative +1 close / -1 open -> absolute", True
        ),
        GripperRule(
            "binarize",
            binarize,
            _binarize_inverse,
            "continuous position, >0.95 open, <0.05 closed, look-ahead fill",
            True,
        ),
        GripperRule(
            "clip",
            clip01,
            lambda g, rng: 2.0 * np.asarray(g, float) - 1.0,
            "raw -1/+1, +1 open -> clip to [0,1]",
            False,
        ),
        GripperRule(
            "invert",
            invert,
            lambda g, rng: 1.0 - np.asarray(g, float),
            "raw 1 closed / 0 open -> 1 - raw",
            False,
        ),
        GripperRule(
            "clip_invert",
            clip_invert,
            lambda g, rng: 1.0 - 2.0 * np.asarray(g, float),
            "raw +1 closed / -1 open -> 1 - clip(raw, 0, 1)",
            False,
        ),
        GripperRule("as_is", as_is, _ident_inverse, "already absolute, 1 open", False),
        GripperRule(
            "bool_open",
            bool_open,
            lambda g, rng: np.asarray(g) > 0.5,
            "boolean open flag -> float",
            True,
        ),
        GripperRule(
            "bool_closed",
            bool_closed,
            lambda g, rng: (np.asarray(g) < 0.5).astype(np.float64),
            "close command (bool or 0/1) -> 1 - value",
            True,
        ),
        GripperRule(
            "constant_open",
            _constant(OPEN),
            _ident_inverse,
            "no gripper signal: always open (1)",
            True,
            needs_source=False,
        ),
        GripperRule(
            "constant_closed",
            _constant(CLOSED),
            _ident_inverse,
            "no gripper signal: always closed (0)",
            True,
            needs_source=False,
        ),
    ]
}


def get_rule(name: str) -> GripperRule:
    """Look up a gripper rule by name; ValueError lists the known ones."""
    try:
        return RULES[name]
    except KeyError:
        raise ValueError(f"unknown gripper rule {name!r}; known: {', '.join(RULES)}") from None
