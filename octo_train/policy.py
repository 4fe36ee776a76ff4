"""Inference: load a run and sample actions in the robot's own units.

    policy = OctoPolicy.load("runs/demo")
    actions = policy.sample_actions(observation, task, dataset_name="bridge_dataset")  # [B, H, A]

``observation``: ``image_<role>`` uint8 [B, W, h, w, 3] (or [B, h, w, 3] for one frame),
optional ``timestep_pad_mask`` [B, W]; ``task``: ``language_instruction`` (list of str) and/or
``image_<role>`` goal images [B, h, w, 3]. Missing cameras or task parts are masked out. The
result is the chunk predicted at the last observed timestep, un-normalized with that dataset's
statistics from the checkpoint (the gripper dimension stays absolute, 1 = open).
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
from typing import Any

import numpy as np

from octo_train.checkpoints import restore_params
from octo_train.config import ModelConfig, TrainConfig
from octo_train.learner import Learner
from octo_train.model import ModelSpec
from octo_train.run_dir import read_run
from octo_train.text import text_encoder
from oxe_pipeline.core import schema
from oxe_pipeline.stream import trajectory

# policies of one model config and spec share one Learner, so its sampling step is compiled
# once for all of them (evaluating several runs of a sweep, or a policy loaded again); the
# sampling step depends on nothing else. A few at most are kept.
SHARED_LEARNERS = 4
_LEARNERS: collections.OrderedDict[str, Learner] = collections.OrderedDict()


def shared_learner(model_cfg: ModelConfig, spec: ModelSpec, train_cfg: TrainConfig) -> Learner:
    """The Learner that samples for policies of ``model_cfg`` and ``spec`` (made on first use)."""
    key = json.dumps([dataclasses.asdict(model_cfg), spec.as_dict()], sort_keys=True)
    if key in _LEARNERS:
        _LEARNERS.move_to_end(key)
    else:
        _LEARNERS[key] = Learner(model_cfg, spec, train_cfg)
        while len(_LEARNERS) > SHARED_LEARNERS:
            _LEARNERS.popitem(last=False)
    return _LEARNERS[key]


@functools.lru_cache(maxsize=4)
def _shared_encoder(name: str):
    """One text encoder per name for every policy (it keeps the embeddings it has made)."""
    return text_encoder(name)


class OctoPolicy:
    """A trained policy: parameters, configs, spec and per-dataset statistics (see above)."""

    def __init__(
        self,
        params,
        model_cfg: ModelConfig,
        spec: ModelSpec,
        train_cfg: TrainConfig,
        statistics: dict[str, Any],
        normalization: str,
    ):
        self.params = params
        self.spec = spec
        self.statistics = statistics
        self.normalization = normalization
        self.learner = shared_learner(model_cfg, spec, train_cfg)
        self.encoder = _shared_encoder(train_cfg.text_encoder)

    @classmethod
    def load(cls, run_dir: str, step: int | None = None) -> OctoPolicy:
        """The policy of a run's checkpoint (the latest unless ``step``)."""
        params, meta = restore_params(run_dir, step)
        return cls(
            params,
            ModelConfig.from_dict(meta["model"]),
            ModelSpec.from_dict(meta["spec"]),
            TrainConfig(**meta["train"]),
            meta["statistics"],
            meta["normalization"],
        )

    @property
    def datasets(self) -> list[str]:
        """The dataset names whose statistics this policy un-normalizes with, sorted."""
        return sorted(self.statistics)

    def inputs(self, observation: dict[str, Any], task: dict[str, Any]) -> dict[str, np.ndarray]:
        """User-facing dicts (see the module docstring) -> the model's input arrays, with pad
        masks for what is missing (keys as ``learner.dummy_inputs``)."""
        w = self.spec.window
        first = next(v for k, v in observation.items() if k.startswith("image_"))
        b = first.shape[0]
        pad = np.asarray(observation.get("timestep_pad_mask", np.ones((b, w), bool)), bool)
        out = {"observation/timestep_pad_mask": pad}
        for role, (h, wd) in self.spec.cameras:
            img = observation.get(schema.image_key(role))
            if img is None:
                out[schema.observation_image_key(role)] = np.zeros((b, w, h, wd, 3), np.uint8)
                out[schema.observation_mask_key(role)] = np.zeros((b, w), bool)
            else:
                img = np.asarray(img)
                if img.ndim == 4:  # one frame: it is the last of the window
                    full = np.zeros((b, w, *img.shape[1:]), img.dtype)
                    full[:, -1] = img
                    img = full
                    out["observation/timestep_pad_mask"] = np.broadcast_to(
                        np.arange(w) == w - 1, (b, w)
                    ).copy()
                out[schema.observation_image_key(role)] = img
                out[schema.observation_mask_key(role)] = out["observation/timestep_pad_mask"].copy()
            goal = task.get(schema.image_key(role))
            if goal is None:
                out[schema.task_image_key(role)] = np.zeros((b, h, wd, 3), np.uint8)
                out[schema.task_mask_key(role)] = np.zeros(b, bool)
            else:
                out[schema.task_image_key(role)] = np.asarray(goal)
                out[schema.task_mask_key(role)] = np.ones(b, bool)
        texts = list(task.get(schema.LANGUAGE_KEY, [""] * b))
        out["task/language_embedding"] = self.encoder(texts)
        out["task/pad_mask_dict/language_instruction"] = np.array([bool(t) for t in texts])
        return out

    def sample_actions(
        self,
        observation: dict[str, Any],
        task: dict[str, Any],
        *,
        dataset_name: str,
        seed: int = 0,
        normalized: bool = False,
        num_samples: int = 1,
    ) -> np.ndarray:
        """Sample an action chunk [B, H, A] for the last timestep, in ``dataset_name``'s units.

        ``num_samples`` > 1 averages that many diffusion samples (an estimate of the expected
        action, for offline error measurements; a robot executes one sample)."""
        import jax

        if dataset_name not in self.statistics:
            raise ValueError(
                f"unknown dataset {dataset_name!r}: this policy knows {', '.join(self.datasets)}"
            )
        st = self.statistics[dataset_name]
        inputs = self.inputs(observation, task)
        draws = [
            np.asarray(
                self.learner.sample(self.params, inputs, jax.random.PRNGKey(seed * 1000 + i))
            )
            for i in range(num_samples)
        ]
        x = np.mean(draws, axis=0)
        b = x.shape[0]
        chunk = x.reshape(b, self.spec.window, self.spec.horizon, self.spec.action_dim)[:, -1]
        dim = int(st.get("action_dim", self.spec.action_dim))
        chunk = chunk[..., :dim]
        if normalized:
            return chunk
        a = st["action"]
        flat = trajectory.unnormalize(chunk.reshape(-1, dim), a, self.normalization, a.get("mask"))
        return flat.reshape(b, self.spec.horizon, dim)


def describe(run_dir: str) -> dict[str, Any]:
    """run.json of a run (model, training settings, datasets)."""
    return read_run(run_dir)
