"""The plants of ``defects``: one function per kind of defect, each planting it on a canonical
episode at its level (easy / middle / hard), and the table ``PLANTS`` the planter picks them
from. Amounts come from the generated world (``scene``) and real sensors, never from a detector.
"""

from __future__ import annotations

import numpy as np

from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.synth import defect_edits as edits
from oxe_pipeline.synth import scene

PLACEHOLDER_TEXTS = {
    "easy": ("",),
    "middle": ("n/a", "None", "TODO", "null", "placeholder", "  "),
    "hard": (' "N/A". ', "'none'", "  TODO  ", "Task.", "NULL."),
}
CLIP_LIMIT = -1.2 * scene.MAX_STEP  # the controller's limit on dz, beyond the world's commands


def _duplicate(planter, ep, defect, rng, role):
    if defect.source not in planter._clean:
        raise OxeError(f"duplicate of {defect.source}: not generated yet")
    copy = planter._clean[defect.source]
    if defect.level == "easy":
        return copy
    copy = edits.with_frames(copy, role, 0, copy.length, "reencode", 40)
    if defect.level == "middle":
        return edits.with_action_noise(copy, 0.0, rng, decimals=3)
    return edits.with_action_noise(copy, 0.001, rng)


def _idle(planter, ep, defect, rng, role):
    steps = 10 if defect.level == "easy" else 4
    jitter = 5e-5 if defect.level == "hard" else 0.0
    return edits.with_idle(ep, int(rng.integers(2, ep.length - 3)), steps, jitter, rng)


def _blank(planter, ep, defect, rng, role):
    start = int(rng.integers(0, ep.length - 8))
    stop = start + int(rng.integers(4, 9))
    mode, amount = {"easy": ("blank", 0.0), "middle": ("dark", 0.03), "hard": ("flat", 0.1)}[
        defect.level
    ]
    return edits.with_frames(ep, role, start, stop, mode, amount, seed=int(rng.integers(1 << 30)))


def _frozen_frames(planter, ep, defect, rng, role):
    noise = 2.0 if defect.level == "hard" else 0.0
    seed = int(rng.integers(1 << 30))
    if role == "wrist":
        return edits.with_frames(ep, role, 0, ep.length, "frozen", noise, seed)
    steps = 10 if defect.level == "easy" else 4
    start = int(rng.integers(1, ep.length - steps - 1))
    return edits.with_frames(ep, role, start, start + steps, "frozen", noise, seed)


def _placeholder(planter, ep, defect, rng, role):
    texts = PLACEHOLDER_TEXTS[defect.level]
    return edits.planted(ep, instruction=texts[int(rng.integers(len(texts)))])


def _short(planter, ep, defect, rng, role):
    steps = {"easy": 1, "middle": 2, "hard": 3}[defect.level]
    return edits.truncated(ep, steps + planter.tail)


def _outlier(planter, ep, defect, rng, role):
    size = {"easy": 20.0, "middle": 4.0, "hard": 2.0}[defect.level] * scene.MAX_STEP
    value = float(rng.choice([-1.0, 1.0])) * size
    return edits.with_action(ep, int(rng.integers(0, ep.length)), int(rng.integers(0, 2)), value)


def _static_gripper(planter, ep, defect, rng, role):
    return edits.with_static_gripper(ep, {"easy": 1.0, "middle": 0.0, "hard": 0.5}[defect.level])


def _clipped(planter, ep, defect, rng, role):
    steps = {"easy": 6, "middle": 4, "hard": 2}[defect.level]
    return edits.with_action_held(ep, 0, steps, 2, CLIP_LIMIT)


def _jump(planter, ep, defect, rng, role):
    step = int(rng.integers(1, 5))
    dim = int(np.argmax(np.abs(ep.action[step, :2])))
    size = {"easy": 1.0, "middle": 0.6, "hard": 0.3}[defect.level] * scene.MAX_STEP
    return edits.with_action(ep, step, dim, -np.sign(ep.action[step, dim] or 1.0) * size)


def _frozen_proprio(planter, ep, defect, rng, role):
    steps = 10 if defect.level == "easy" else 4
    start = int(rng.integers(1, ep.length - steps - 1))
    jitter = 1e-4 if defect.level == "hard" else 0.0
    edit = edits.held_rows(start, start + steps, jitter, seed=int(rng.integers(1 << 30)))
    return edits.with_proprio_edit(ep, edit)


def _random(planter, ep, defect, rng, role):
    return edits.with_random_actions(ep, rng)


PLANTS = {
    "duplicate": _duplicate,
    "idle": _idle,
    "blank_frames": _blank,
    "frozen_frames": _frozen_frames,
    "placeholder_instruction": _placeholder,
    "short": _short,
    "outlier_action": _outlier,
    "static_gripper": _static_gripper,
    "clipped": _clipped,
    "action_jump": _jump,
    "frozen_proprio": _frozen_proprio,
    "random_actions": _random,
}
