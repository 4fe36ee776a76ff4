"""Training: overfitting, checkpoints, resume, `oxe train`, inference, finetuning."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from oxe_cli import OXE, oxe

from octo_train import checkpoints
from octo_train import train as T
from octo_train.config import TrainConfig, model_config
from octo_train.data import SPEC_SETTINGS
from octo_train.metrics import read_metrics
from octo_train.policy import OctoPolicy
from octo_train.text import text_encoder
from oxe_pipeline.stream import Stream
from oxe_pipeline.stream import manifest as M

FAST = dict(text_encoder="hash", warmup_steps=5, log_every=1, eval_batches=1)


@pytest.fixture(scope="module")
def fixed_batch(mixed_manifest):
    m = M.load_manifest(mixed_manifest)
    enc = text_encoder("hash")
    spec = T.spec_from_manifest(m, enc.dim)
    with Stream(m, batch_size=4) as s:
        batch = next(s)
    return m, spec, T.prepare(batch, spec, enc)


def test_dummy_model_overfits_a_fixed_batch(fixed_batch):
    _, spec, (inputs, actions, mask) = fixed_batch
    learner = T.Learner(
        model_config("dummy"),
        spec,
        TrainConfig(learning_rate=3e-3, warmup_steps=10, weight_decay=0.0),
    )
    params, opt = learner.init()
    rng = jax.random.PRNGKey(1)
    before = float(learner.eval_step(params, inputs, actions, mask, rng))
    for step in range(600):
        params, opt, _ = learner.train_step(params, opt, step, inputs, actions, mask)
    after = float(learner.eval_step(params, inputs, actions, mask, rng))
    assert after < before / 10, (before, after)
    # the overfit policy samples the recorded (normalized) actions back
    sampled = np.asarray(learner.sample(params, inputs, jax.random.PRNGKey(0))).reshape(
        actions.shape
    )
    m = np.asarray(mask)
    err = np.mean((sampled[m] - np.asarray(actions)[m]) ** 2)
    assert err < 0.1 * np.var(np.asarray(actions)[m]) + 1e-3, err


def test_checkpoint_round_trips_bit_exactly(fixed_batch, tmp_path):
    _, spec, (inputs, actions, mask) = fixed_batch
    learner = T.Learner(model_config("dummy"), spec, TrainConfig(warmup_steps=2))
    params, opt = learner.init()
    for step in range(3):
        params, opt, _ = learner.train_step(params, opt, step, inputs, actions, mask)
    mngr = checkpoints.checkpoint_manager(str(tmp_path), keep=2)
    checkpoints.save_checkpoint(mngr, 3, params, opt, {"step": 3, "stream": {"samples": 12}})
    fresh_p, fresh_o = learner.init(seed=99)
    p2, o2, meta = checkpoints.restore_checkpoint(mngr, 3, fresh_p, fresh_o)
    for a, b in zip(
        jax.tree_util.tree_leaves((params, opt)), jax.tree_util.tree_leaves((p2, o2)), strict=True
    ):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert meta == {"step": 3, "stream": {"samples": 12}}
    assert not [d for d in os.listdir(tmp_path / "checkpoints") if "tmp" in d]


def test_resume_gives_the_same_next_losses(mixed_manifest, tmp_path):
    def run(out, steps, resume=False):
        cfg = TrainConfig(steps=steps, batch_size=2, checkpoint_every=3, eval_every=100, **FAST)
        return T.train(
            mixed_manifest, str(out), model="dummy", train_cfg=cfg, resume=resume, progress=False
        )

    run(tmp_path / "a", 6)
    run(tmp_path / "b", 3)
    run(tmp_path / "b", 6, resume=True)
    a = {r["step"]: r["loss"] for r in read_metrics(str(tmp_path / "a"))}
    b = {r["step"]: r["loss"] for r in read_metrics(str(tmp_path / "b"))}
    assert sorted(b) == [1, 2, 3, 4, 5, 6]
    for step in (4, 5, 6):
        assert a[step] == b[step], step


def test_resume_restores_the_saved_stream_state_and_replays_old_checkpoints(
    mixed_manifest, tmp_path, capsys, monkeypatch
):
    def run(out, steps, resume=False):
        cfg = TrainConfig(steps=steps, batch_size=2, checkpoint_every=3, eval_every=100, **FAST)
        T.train(
            mixed_manifest, str(out), model="dummy", train_cfg=cfg, resume=resume, progress=False
        )
        return {r["step"]: r["loss"] for r in read_metrics(str(out))}

    a = run(tmp_path / "a", 6)
    run(tmp_path / "b", 3)
    _, meta = checkpoints.restore_params(str(tmp_path / "b"))
    source = meta["stream"]["source"]
    assert meta["stream"]["samples"] == 6 == source["emitted"]
    assert len(source["buffer"]["t"]) == 300  # the shuffle buffer, as frame references
    capsys.readouterr()
    b = run(tmp_path / "b", 6, resume=True)
    out = capsys.readouterr().out
    assert "stream: restored from the checkpoint's saved state at sample 6" in out
    assert "replayed" not in out
    # a checkpoint from before saved stream states holds the position only: replayed
    real_state = Stream.state
    monkeypatch.setattr(
        Stream, "state", lambda self: {k: v for k, v in real_state(self).items() if k != "source"}
    )
    run(tmp_path / "c", 3)
    monkeypatch.undo()
    capsys.readouterr()
    c = run(tmp_path / "c", 6, resume=True)
    assert "stream: replayed 6 samples" in capsys.readouterr().out
    for step in (4, 5, 6):
        assert a[step] == b[step] == c[step], step


def test_oxe_train_runs_and_its_loss_falls(mixed_manifest, tmp_path):
    out = tmp_path / "run"
    proc = oxe(
        "train",
        mixed_manifest,
        "--out",
        str(out),
        "--config",
        "dummy",
        "--steps",
        "60",
        "--batch-size",
        "4",
        "--lr",
        "1e-3",
        "--warmup",
        "10",
        "--eval-every",
        "30",
        "--checkpoint-every",
        "30",
        "--log-every",
        "1",
        "--text-encoder",
        "hash",
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    metrics = read_metrics(str(out))
    losses = [r["loss"] for r in metrics]
    assert np.mean(losses[-10:]) < np.mean(losses[:10])
    assert any("val_loss" in r for r in metrics) and sorted(os.listdir(out / "checkpoints")) == [
        "30",
        "60",
    ]
    assert os.listdir(out / "tensorboard")
    run = json.load(open(out / "run.json"))
    assert run["model"]["name"] == "dummy" and "bridge_dataset" in run["statistics"]
    # a second run into the same directory is refused unless it resumes
    again = oxe(
        "train",
        mixed_manifest,
        "--out",
        str(out),
        "--config",
        "dummy",
        "--steps",
        "2",
        "--text-encoder",
        "hash",
    )
    assert again.returncode == 2 and "--resume" in again.stderr

    policy = OctoPolicy.load(str(out))
    with Stream(M.load_manifest(mixed_manifest), batch_size=2) as s:
        b = next(s)
    obs = {
        k.removeprefix("observation/"): v
        for k, v in b.items()
        if k.startswith("observation/image_")
    }
    obs["timestep_pad_mask"] = b["observation/timestep_pad_mask"]
    task = {
        "language_instruction": list(b["task/language_instruction"]),
        "image_primary": b["task/image_primary"],
    }
    actions = policy.sample_actions(obs, task, dataset_name="taco_play")
    assert actions.shape == (2, 4, 7) and np.isfinite(actions).all()
    with pytest.raises(ValueError, match="unknown dataset 'kuka'.*bridge_dataset"):
        policy.sample_actions(obs, task, dataset_name="kuka")


def test_finetune_to_a_new_action_space_keeps_the_transformer(
    mixed_manifest, tmp_path, session_dir
):
    base = tmp_path / "base"
    T.train(
        mixed_manifest,
        str(base),
        model="dummy",
        train_cfg=TrainConfig(steps=2, batch_size=2, checkpoint_every=2, **FAST),
        progress=False,
    )
    # a manifest whose data has a 14-D bimanual action space
    from oxe_pipeline import convert
    from oxe_pipeline.synth import samples
    from standardizers import registry

    data = tmp_path / "aloha_std"
    src = samples.generate_dataset(
        "aloha_mobile", str(tmp_path / "raw"), episodes={"train": 3}, length=(30, 40)
    )
    convert.convert(
        registry.get("aloha_mobile"),
        src,
        str(data),
        convert.ConvertOptions(progress=False, image_size=(64, 64), wrist_size=(32, 32)),
    )
    mix = tmp_path / "bimanual.toml"
    mix.write_text(
        'name = "bimanual"\n[[datasets]]\nname = "aloha_mobile"\n[stream]\nshuffle_buffer = 50\nimage_sizes = {primary = [64, 64], wrist = [32, 32]}\n'
    )
    m = tmp_path / "m.json"
    M.write_manifest(M.build_manifest(str(mix), str(data)), str(m))
    result = T.train(
        str(m),
        str(tmp_path / "ft"),
        model="dummy",
        train_cfg=TrainConfig(steps=2, batch_size=2, checkpoint_every=2, **FAST),
        init_from=str(base),
        progress=False,
    )
    # only the parts of the head whose shapes depend on the action space are new
    assert sorted(result.reinitialized) == [
        "['action_head']['input']['kernel']",
        "['action_head']['output']['bias']",
        "['action_head']['output']['kernel']",
    ]
    ft = OctoPolicy.load(str(tmp_path / "ft"))
    assert ft.spec.action_dim == 14
    actions_shape = ft.learner.spec.horizon, ft.spec.action_dim
    assert actions_shape == (4, 14)


def _primary_only_manifest(mixed_data_dir, tmp_path) -> str:
    mix = tmp_path / "primary_only.toml"
    mix.write_text(
        'name = "primary_only"\n[[datasets]]\nname = "bridge_dataset"\n'
        '[stream]\nshuffle_buffer = 50\nimage_sizes = {primary = [64, 64], wrist = "off"}\n'
    )
    path = tmp_path / "primary_only.json"
    M.write_manifest(M.build_manifest(str(mix), mixed_data_dir), str(path))
    return str(path)


def test_oxe_train_init_adds_a_camera_and_says_what_it_reinitialized(
    mixed_data_dir, mixed_manifest, tmp_path
):
    base = tmp_path / "base"
    T.train(
        _primary_only_manifest(mixed_data_dir, tmp_path),
        str(base),
        model="dummy",
        train_cfg=TrainConfig(steps=2, batch_size=2, checkpoint_every=2, **FAST),
        progress=False,
    )
    with Stream(M.load_manifest(_primary_only_manifest(mixed_data_dir, tmp_path))) as s:
        assert not any("wrist" in k for k in next(s))  # the left-out camera is not streamed
    cli = [*OXE, "train", mixed_manifest, "--steps", "2"]
    cli += ["--batch-size", "2", "--warmup", "1", "--checkpoint-every", "2", "--eval-every", "2"]
    # no --config / --text-encoder: both come from the pretrained run (dummy, hash)
    ft = subprocess.run(
        [*cli, "--out", str(tmp_path / "ft"), "--init", str(base)], capture_output=True, text=True
    )
    assert ft.returncode == 0, ft.stderr[-2000:]
    run = json.load(open(tmp_path / "ft" / "run.json"))
    assert run["model"]["name"] == "dummy" and run["train"]["text_encoder"] == "hash"
    reinit = run["reinitialized"]
    assert reinit and all("wrist" in p for p in reinit), reinit  # only the new camera's tokenizers
    for p in reinit:
        assert f"re-initialized {p}" in ft.stdout
    # killed before its first checkpoint, a finetune resumes from the pretrained run again
    import shutil

    shutil.rmtree(tmp_path / "ft" / "checkpoints")
    again = T.train(
        mixed_manifest,
        str(tmp_path / "ft"),
        train_cfg=TrainConfig(steps=2, batch_size=2),
        resume=True,
        progress=False,
    )
    assert again.reinitialized == reinit and again.model == "dummy"
    # a size other than the pretrained one cannot keep its transformer: refused, named
    other = subprocess.run(
        [*cli, "--out", str(tmp_path / "ft2"), "--init", str(base), "--config", "octo-tiny"],
        capture_output=True,
        text=True,
    )
    assert other.returncode == 2 and "is a dummy run" in other.stderr


def test_sample_actions_after_overfitting_returns_the_recorded_actions_in_robot_units(tmp_path):
    """Train a dummy policy on one short episode until it memorizes it, then ask the inference
    API for actions on that episode's observations: they come back in taco_play's own units,
    close to what was recorded."""
    from oxe_pipeline import convert
    from oxe_pipeline.stream import trajectory
    from oxe_pipeline.synth import samples
    from standardizers import registry

    src = samples.generate_dataset(
        "taco_play", str(tmp_path / "raw"), episodes={"train": 1}, length=(12, 12)
    )
    opts = convert.ConvertOptions(progress=False, image_size=(32, 32), wrist_size=(32, 32))
    convert.convert(registry.get("taco_play"), src, str(tmp_path / "std"), opts)
    mix = tmp_path / "one.toml"
    mix.write_text(
        'name = "one"\n[[datasets]]\nname = "taco_play"\n[stream]\nshuffle_buffer = 12\n'
        "holdout_fraction = 0.0\naugment = false\nimage_sizes = {primary = [32, 32], wrist = [32, 32]}\n"
    )
    m = tmp_path / "m.json"
    M.write_manifest(M.build_manifest(str(mix), str(tmp_path / "std")), str(m))
    run = tmp_path / "run"
    cfg = TrainConfig(
        steps=800,  # early goal fusion memorizes a little slower than late fusion did in 500
        batch_size=12,
        learning_rate=3e-3,
        warmup_steps=20,
        weight_decay=0.0,
        checkpoint_every=800,
        eval_every=1000,
        eval_batches=0,
        log_every=50,
        text_encoder="hash",
    )
    T.train(str(m), str(run), model="dummy", train_cfg=cfg, progress=False)

    manifest = M.load_manifest(str(m))
    with Stream(manifest, batch_size=12) as s:
        b = next(s)
    policy = OctoPolicy.load(str(run))
    obs = {k.removeprefix("observation/"): v for k, v in b.items() if k.startswith("observation/")}
    obs = {k: v for k, v in obs.items() if k.startswith("image_") or k == "timestep_pad_mask"}
    task = {
        "language_instruction": list(b["task/language_instruction"]),
        "image_primary": b["task/image_primary"],
        "image_wrist": b["task/image_wrist"],
    }
    got = policy.sample_actions(obs, task, dataset_name="taco_play", num_samples=8)
    st = manifest["datasets"][0]["statistics"]["action"]
    valid = b["action_pad_mask"][:, -1, :, 0]
    recorded = trajectory.unnormalize(
        b["action"][:, -1][valid], st, manifest["stream"]["normalization"], st["mask"]
    )
    motion = slice(0, 6)
    err = np.mean((got[valid][:, motion] - recorded[:, motion]) ** 2, axis=0)
    spread = np.var(recorded[:, motion], axis=0) + 1e-12
    moving = np.array(st["std"][:6]) > 1e-6
    # one straight approach then a lift: each dimension's spread over the episode is small (a
    # few mm), so memorized means within half of it; wrong units would be off by far more
    assert (err[moving] < 0.5 * spread[moving]).all(), (err, spread)
    assert np.mean((got[valid][:, 6] > 0.5) == (recorded[:, 6] > 0.5)) > 0.9


@pytest.mark.parametrize("key", SPEC_SETTINGS)
def test_stream_overrides_that_change_the_model_inputs_are_refused(key, tmp_path):
    # the spec comes from the manifest; a window or image size the stream alone changed would
    # feed the model batches of another shape (a broadcasting error deep in the step)
    with pytest.raises(T.OxeError, match=key):
        T.train(str(tmp_path / "m.json"), str(tmp_path / "run"), stream_overrides={key: 1})
    assert not (tmp_path / "run").exists()


def test_the_tensorboard_writer_leaves_pytorch_unimported_and_importable(tmp_path):
    """tensorboardX would import PyTorch (seconds) for tensors the metrics never are."""
    code = (
        "import sys\n"
        "from octo_train.metrics import log_metrics, tensorboard_writer\n"
        f"w = tensorboard_writer({str(tmp_path)!r})\n"
        f"log_metrics({str(tmp_path)!r}, w, {{'step': 3, 'loss': 1.5}})\n"
        "assert 'torch' not in sys.modules, 'imported'\n"
        "import torch\n"
        "print(torch.zeros(2).sum().item())\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "0.0", proc.stderr[-2000:]
    assert os.listdir(tmp_path / "tensorboard")
    assert read_metrics(str(tmp_path)) == [{"step": 3, "loss": 1.5}]
