"""A run's directory: RUN_DIR/run.json (model and training configs, spec, statistics, what it
finetunes from), what each checkpoint carries of it, and the settings a resumed or finetuning run
takes from an earlier one."""

from __future__ import annotations

import dataclasses
import json
import os
from typing import TYPE_CHECKING, Any

import numpy as np

from octo_train.config import ModelConfig, TrainConfig
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.core.files import read_json, write_json_atomically

if TYPE_CHECKING:  # (a type only: run.json is read without JAX)
    from octo_train.model import ModelSpec

RUN_FILE = "run.json"
# what every checkpoint carries of run.json, so a checkpoint alone rebuilds the policy
CHECKPOINTED_RUN_INFO = ("model", "train", "spec", "statistics", "normalization", "manifest")


def read_run(run_dir: str) -> dict[str, Any] | None:
    """A run's run.json (model and training configs, spec, statistics), None if it has none."""
    path = os.path.join(run_dir, RUN_FILE)
    return read_json(path) if os.path.exists(path) else None


def write_run(run_dir: str, run_info: dict[str, Any]) -> None:
    """Write ``run_info`` (see ``run_info``) as RUN_DIR/run.json, atomically."""
    write_json_atomically(os.path.join(run_dir, RUN_FILE), run_info)


def run_info(
    cfg: ModelConfig,
    train_cfg: TrainConfig,
    spec: ModelSpec,
    manifest_path: str,
    manifest: dict[str, Any],
    parameters: int,
    init_from: str | None,
    reinitialized: list[str],
) -> dict[str, Any]:
    """What run.json says of a run: configs, spec, manifest and mixture, parameter count, the
    pretrained run and the tensors re-initialized from it, per-dataset statistics (with each
    dataset's action dimension) and the normalization."""
    return {
        "model": dataclasses.asdict(cfg),
        "train": train_cfg.as_dict(),
        "spec": spec.as_dict(),
        "manifest": os.path.abspath(manifest_path),
        "mixture": manifest["mixture"]["name"],
        "parameters": parameters,
        "init_from": init_from,
        "reinitialized": reinitialized,
        "statistics": {
            d["name"]: {**d["statistics"], "action_dim": d["layout"]["action_dim"]}
            for d in manifest["datasets"]
        },
        "normalization": manifest["stream"]["normalization"],
    }


def checkpoint_meta(info: dict[str, Any], step: int, stream_state: dict[str, Any]) -> dict:
    """The JSON metadata item of a checkpoint at ``step``: the step, the stream's state
    (``Stream.state()``: its position and what resumes it without replay) and the
    CHECKPOINTED_RUN_INFO part of ``info``, as plain JSON values."""
    meta = {
        "step": step,
        "stream": stream_state,
        **{k: info[k] for k in CHECKPOINTED_RUN_INFO},
    }
    return json.loads(json.dumps(meta, default=_jsonable))


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, tuple):
        return list(x)
    raise TypeError(type(x))


def pretrained_text_encoder(run_dir: str) -> str | None:
    """The text encoder a finished run was trained with (None when it does not say)."""
    run = read_run(run_dir)
    return run["train"].get("text_encoder") if run else None


def resumed_settings(
    run_dir: str, train_cfg: TrainConfig, init_from: str | None
) -> tuple[str, dict[str, Any], TrainConfig, str | None]:
    """What a resumed run keeps of its run.json: (model size name, model overrides, its training
    config with ``train_cfg.steps``, the run it finetunes from). Switching ``init_from`` is refused."""
    saved = read_run(run_dir)
    model, overrides = saved["model"]["name"], tuple_fields(saved["model"])
    train_cfg = dataclasses.replace(TrainConfig(**saved["train"]), steps=train_cfg.steps)
    if (
        init_from
        and saved.get("init_from")
        and os.path.abspath(init_from) != os.path.abspath(saved["init_from"])
    ):
        raise OxeError(
            f"{run_dir} finetunes from {saved['init_from']}; --resume cannot switch it to {init_from}"
        )
    init_from = init_from or saved.get("init_from")  # killed before its first checkpoint
    return model, overrides, train_cfg, init_from


def pretrained_model(
    init_from: str, model: str | None, overrides: dict[str, Any] | None, train_cfg: TrainConfig
) -> tuple[str, dict[str, Any] | None]:
    """The model size to finetune with: (name, overrides), the pretrained run's own (its
    transformer is what is kept). A different ``model`` is refused; a different text encoder is
    allowed and said."""
    pre = read_run(init_from)
    if pre is None:
        raise OxeError(f"--init {init_from}: not a training run (no {RUN_FILE})")
    name = pre["model"]["name"]
    if model is not None and model != name:
        raise OxeError(
            f"--init {init_from} is a {name} run; finetuning keeps its transformer, so the model "
            f"must be {name} (leave --config out), not {model}"
        )
    encoder = pre["train"].get("text_encoder")
    if encoder and encoder != train_cfg.text_encoder:
        print(
            f"finetuning note: language is embedded with {train_cfg.text_encoder!r}, the "
            f"pretrained run used {encoder!r}; the language projection is re-learned"
        )
    return name, {**tuple_fields(pre["model"]), **(overrides or {})}


def tuple_fields(model_dict: dict[str, Any]) -> dict[str, Any]:
    """A saved model config -> the overrides that rebuild it from its size name."""
    cfg = dataclasses.asdict(ModelConfig.from_dict(model_dict))
    cfg.pop("name")
    return cfg
