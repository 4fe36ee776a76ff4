"""The set-up of `oxe train` (``train.train``): the devices, the configs (from the arguments, a
resumed run's run.json or the pretrained run), the learner, the run directory; and the state the
loop starts from (fresh, the latest checkpoint, or merged from a pretrained run), and run.json.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

from octo_train import parallel
from octo_train.checkpoints import (
    checkpoint_manager,
    merge_pretrained,
    restore_checkpoint,
    restore_params,
)
from octo_train.config import ModelConfig, TrainConfig, model_config
from octo_train.data import spec_from_manifest
from octo_train.learner import Learner
from octo_train.metrics import truncate_metrics
from octo_train.model import ModelSpec, count_params
from octo_train.run_dir import (
    RUN_FILE,
    pretrained_model,
    pretrained_text_encoder,
    resumed_settings,
    run_info,
    write_run,
)
from octo_train.text import TextEncoder, text_encoder
from oxe_pipeline.core.errors import OxeError
from oxe_pipeline.stream import Stream
from oxe_pipeline.stream.manifest import load_manifest


@dataclasses.dataclass
class Run:
    """What the stages of one ``train()`` call share, fixed at set-up (``set_up``)."""

    manifest_path: str
    run_dir: str
    manifest: dict[str, Any]
    cfg: ModelConfig
    train_cfg: TrainConfig
    encoder: TextEncoder
    spec: ModelSpec
    learner: Learner
    init_from: str | None
    continuing: bool  # resuming a run that has its run.json
    layout: dict[str, Any]  # devices, processes and how the batch divides (parallel.py)

    @property
    def primary(self) -> bool:
        """Whether this process writes the run's files (process 0 of a multi-process run)."""
        return self.layout["process_index"] == 0

    @property
    def rows(self) -> tuple[int, int]:
        """This process's rows of every global batch."""
        n = self.layout["per_process_batch"]
        return self.layout["process_index"] * n, (self.layout["process_index"] + 1) * n


@dataclasses.dataclass
class State:
    """Where the loop starts: parameters, optimizer state, step and the stream's saved state
    (None: a fresh stream)."""

    params: Any
    opt_state: Any
    start_step: int = 0
    stream_state: dict[str, Any] | None = None
    reinitialized: list[str] = dataclasses.field(default_factory=list)


def set_up(
    manifest_path: str,
    run_dir: str,
    model: str | None,
    model_overrides: dict[str, Any] | None,
    train_cfg: TrainConfig | None,
    resume: bool,
    init_from: str | None,
    pcfg: parallel.ParallelConfig,
) -> Run:
    """The devices (joining a multi-process run when asked), the configs (from the arguments, a
    resumed run's run.json or the pretrained run), the text encoder, the spec and the learner;
    refuses to overwrite a run without ``resume``."""
    topo = parallel.initialize(pcfg.coordinator, pcfg.num_processes, pcfg.process_id)
    train_cfg = train_cfg or TrainConfig()
    try:
        layout = parallel.batch_layout(train_cfg.batch_size, topo, pcfg.accumulate)
    except ValueError as exc:
        raise OxeError(f"--batch-size: {exc}") from None
    if train_cfg.text_encoder is None:  # (a resumed run takes its own from run.json below)
        pre = pretrained_text_encoder(init_from) if init_from else None
        train_cfg = dataclasses.replace(train_cfg, text_encoder=pre or "use")
    manifest = load_manifest(manifest_path)
    continuing = _open_run_dir(run_dir, resume, primary=topo.process_index == 0)
    parallel.barrier("run dir checked")  # nobody writes the run dir before all have looked
    if continuing:
        model, model_overrides, train_cfg, init_from = resumed_settings(
            run_dir, train_cfg, init_from
        )
    elif init_from:
        model, model_overrides = pretrained_model(init_from, model, model_overrides, train_cfg)
    cfg = model_config(model or "octo-tiny", **(model_overrides or {}))
    encoder = text_encoder(train_cfg.text_encoder)
    spec = spec_from_manifest(manifest, encoder.dim)
    learner = Learner(
        cfg, spec, train_cfg, shard_params=pcfg.shard_params, accumulate=pcfg.accumulate
    )
    return Run(
        manifest_path,
        run_dir,
        manifest,
        cfg,
        train_cfg,
        encoder,
        spec,
        learner,
        init_from,
        continuing,
        layout,
    )


def _open_run_dir(run_dir: str, resume: bool, primary: bool = True) -> bool:
    """Create ``run_dir`` if missing -> whether it holds a run to continue; a run there without
    ``resume`` is refused (OxeError; by the primary process, the one that writes it)."""
    os.makedirs(run_dir, exist_ok=True)
    run_file = os.path.join(run_dir, RUN_FILE)
    if os.path.exists(run_file) and not resume and primary:
        raise OxeError(
            f"{run_dir} already holds a run; pass --resume to continue it or choose another --out"
        )
    return resume and os.path.exists(run_file)


def initial_state(run: Run, resume: bool) -> tuple[State, Any]:
    """(the state the loop starts from, the run's checkpoint manager): fresh parameters, the
    latest checkpoint when resuming (metrics logged after it are dropped), or, without a
    checkpoint, the pretrained run's parameters merged in when finetuning."""
    params, opt_state = run.learner.init()
    mngr = checkpoint_manager(run.run_dir, run.train_cfg.keep_checkpoints)
    state = State(params, opt_state)
    latest = mngr.latest_step() if resume else None
    if latest is not None:
        params, opt_state, meta = restore_checkpoint(mngr, latest, params, opt_state)
        state = State(params, opt_state, int(meta["step"]), meta["stream"])
        if run.primary:
            truncate_metrics(run.run_dir, state.start_step)
    elif resume and run.primary:  # killed before its first checkpoint: start over, log once
        truncate_metrics(run.run_dir, 0)
    if latest is None and run.init_from:
        state = _finetuning_state(run.learner, params, run.init_from)
    return state, mngr


def resumed_note(stream: Stream) -> str:
    """The log line that says how the stream got back to the checkpoint's position."""
    if stream.replayed:
        return (
            f"stream: replayed {stream.replayed} samples to the checkpoint's position "
            "(the checkpoint predates saved stream states)"
        )
    return f"stream: restored from the checkpoint's saved state at sample {stream.samples}"


def _finetuning_state(learner: Learner, params, init_from: str) -> State:
    """Fresh ``params`` with every tensor the pretrained run shares copied in, a fresh optimizer
    state; the re-initialized paths are listed on stdout."""
    pre_params, _ = restore_params(init_from)
    params, kept, reinit = merge_pretrained(params, pre_params)
    params, opt_state = learner.place_state(params, learner.tx.init(params))
    print(
        f"finetuning from {init_from}: kept {len(kept)} pretrained tensors, re-initialized {len(reinit)}:"
    )
    for path in reinit:
        print(f"  re-initialized {path}")
    return State(params, opt_state, reinitialized=reinit)


def record_run(run: Run, state: State) -> dict[str, Any]:
    """The run's run.json contents, written unless a resumed run has it already."""
    info = run_info(
        run.cfg,
        run.train_cfg,
        run.spec,
        run.manifest_path,
        run.manifest,
        count_params(state.params),
        run.init_from,
        state.reinitialized,
    )
    info["parallel"] = run.layout
    if not run.continuing and run.primary:
        write_run(run.run_dir, info)
    return info
