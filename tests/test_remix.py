"""Learned mixture weights (octo_train/remix.py, `oxe mix learn`): a dataset of random actions
loses weight, deterministically for a seed; the weight update and the binned loss are right."""

import json
import os

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from mixtures import load_mixture
from mixtures.resolve import resolve
from octo_train import remix

NAMES = ("bridge_dataset", "fractal20220817_data", "taco_play")
BAD = "taco_play"


def _random_actions(raw, split, index):
    """taco_play's raw actions replaced by noise nothing in the images explains."""
    rng = np.random.default_rng([index, 99])
    act = raw["steps"]["action"]["rel_actions_world"]
    noise = rng.uniform(-1.0, 1.0, act.shape).astype(act.dtype)
    noise[:, 6] = rng.choice([-1.0, 1.0], len(act))
    raw["steps"]["action"]["rel_actions_world"] = noise
    return raw


@pytest.fixture(scope="module")
def bad_mixture(tmp_path_factory):
    """Three converted datasets of about the same size, taco_play's actions random; the
    mixture file over them (size-balanced, tiny images)."""
    from oxe_pipeline import convert
    from oxe_pipeline.synth import samples
    from standardizers import registry

    base = tmp_path_factory.mktemp("remix")
    data_dir, raw = str(base / "std"), str(base / "raw")
    opts = convert.ConvertOptions(progress=False, image_size=(32, 32), wrist_size=(16, 16))
    for name in NAMES:
        src = samples.generate_dataset(
            name,
            raw,
            episodes={"train": 14},
            length=(16, 22),
            mutate=_random_actions if name == BAD else None,
        )
        convert.convert(registry.get(name), src, data_dir, opts)
    mix = base / "mix.toml"
    mix.write_text(
        'name = "three"\nrules = ["require_eef_delta"]\n'
        + "".join(f'[[datasets]]\nname = "{n}"\n' for n in NAMES)
        + "[stream]\nshuffle_buffer = 400\nbatch_size = 16\n"
        "image_sizes = {primary = [32, 32], wrist = [16, 16]}\n"
    )
    return str(mix), data_dir, base


CFG = remix.RemixConfig(
    model="dummy", reference_steps=80, proxy_steps=50, batch_size=16, text_encoder="hash"
)


def test_random_actions_get_less_than_half_their_weight_deterministically(bad_mixture):
    from oxe_pipeline.app import mix_learn

    mix, data_dir, base = bad_mixture
    out = str(base / "learned.toml")
    seen = []  # what the progress callback is told: (phase, step, total, loss, weights)
    first = mix_learn.run_learn(mix, data_dir, out, CFG, progress=lambda *a: seen.append(a))
    shares = {d["name"]: d for d in first["datasets"]}
    assert shares[BAD]["learned"] < 0.5 * shares[BAD]["initial"], shares
    assert min(shares.values(), key=lambda d: d["ratio"])["name"] == BAD  # it loses the most
    # the files: a mixture whose shares are the learned weights, its provenance and the plot
    res = resolve(load_mixture(out), data_dir)
    got = {d.name: d.share for d in res.datasets}
    for name, d in shares.items():
        assert got[name] == pytest.approx(d["learned"], abs=1e-5)
    side = json.loads((base / "learned.json").read_text())
    assert side["config"]["seed"] == 0 and side["config"]["model"] == "dummy"
    assert len(side["history"]) == CFG.proxy_steps and set(side["fingerprints"]) == set(NAMES)
    assert os.path.getsize(base / "learned.png") > 1000
    # progress: every step of each phase in order, its loss, the weights of that moment
    phases = [(p, step, total) for p, step, total, _, _ in seen]
    assert phases == [("reference", i + 1, 80) for i in range(80)] + [
        ("proxy", i + 1, 50) for i in range(50)
    ]
    assert [a[3] for a in seen] == side["reference_loss"] + side["proxy_loss"]
    assert all(list(a[4]) == list(NAMES) for a in seen)
    assert [list(a[4].values()) for a in seen[80:]] == side["history"]
    assert list(seen[0][4].values()) == side["initial"]  # the reference run: initial weights
    # the stored 32x32 / 16x16 images are under the default 64x64: learned as they are
    assert first["image_sizes"] == {"primary": [32, 32], "wrist": [16, 16]}
    assert side["config"]["image_size"] == [64, 64] and first["devices"] == 1
    again = mix_learn.run_learn(mix, data_dir, str(base / "again.toml"), CFG)
    assert [d["learned"] for d in again["datasets"]] == [d["learned"] for d in first["datasets"]]
    assert (base / "again.toml").read_text().split("[[datasets]]")[1:] == open(out).read().split(
        "[[datasets]]"
    )[1:]


def test_mix_learn_cli_and_inspect_show_the_learned_shares(bad_mixture):
    from oxe_pipeline.app.cli import main

    mix, data_dir, base = bad_mixture
    out = str(base / "cli.toml")
    args = ["mix", "learn", mix, "--data-dir", data_dir, "--out", out, "--model", "dummy"]
    args += ["--reference-steps", "5", "--proxy-steps", "4", "--text-encoder", "hash", "--json"]
    r = CliRunner().invoke(main, [*args, "--image-size", "16"], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)  # stdout holds the JSON alone; the progress is on stderr
    assert {d["name"] for d in summary["datasets"]} == set(NAMES)
    assert summary["image_sizes"] == {"primary": [16, 16], "wrist": [16, 16]}
    # a bar per phase: its steps, the loss and the current weights
    assert "mix learn: reference" in r.stderr and "mix learn: proxy" in r.stderr
    assert "5/5" in r.stderr and "4/4" in r.stderr and "loss " in r.stderr
    assert "bridge_dataset " in r.stderr and "taco_play " in r.stderr and "%" in r.stderr
    with open(base / "cli.json") as f:
        assert json.load(f)["config"]["image_sizes"] == summary["image_sizes"]
    assert sum(d["learned"] for d in summary["datasets"]) == pytest.approx(1.0, abs=1e-5)
    r = CliRunner().invoke(
        main,
        ["inspect", "--mixture", out, "--data-dir", data_dir, "--json"],
        catch_exceptions=False,
    )
    assert r.exit_code == 0, r.output
    shares = {d["name"]: d["share"] for d in json.loads(r.output)["datasets"]}
    for d in summary["datasets"]:
        assert shares[d["name"]] == pytest.approx(d["learned"], abs=1e-5)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(0.01, 1.0), min_size=2, max_size=6),
    st.floats(0.0, 5.0),
    st.floats(0.0, 1.0),
)
def test_weight_update_is_a_distribution_that_favours_excess(raw, eta, smoothing):
    initial = np.asarray(raw) / np.sum(raw)
    excess = np.zeros(len(initial))
    excess[0] = 1.0
    new = remix.update_weights(initial, excess, initial, eta, smoothing)
    assert new.sum() == pytest.approx(1.0) and (new >= 0).all()
    assert new[0] >= initial[0] - 1e-12  # the domain with excess never loses weight
    same = remix.update_weights(initial, np.zeros(len(initial)), initial, eta, smoothing)
    np.testing.assert_allclose(same, initial, atol=1e-12)


def test_binned_loss_is_scale_free_and_masked():
    bins = 100
    actions = np.linspace(-1, 1, 2 * 2 * 3 * 7).reshape(2, 2, 3, 7).astype(np.float32)
    idx = np.asarray(remix.action_bins(actions, bins))
    assert idx.min() == 0 and idx.max() == bins - 1
    uniform = np.zeros((*actions.shape, bins), np.float32)
    loss = np.asarray(remix.per_sample_loss(uniform, actions, np.ones(actions.shape, bool), bins))
    np.testing.assert_allclose(loss, np.log(bins), rtol=1e-5)  # a uniform guess: log(bins) nats
    sure = np.where(np.arange(bins) == idx[..., None], 50.0, -50.0).astype(np.float32)
    mask = np.ones(actions.shape, bool)
    mask[1] = False  # a sample with nothing valid has loss 0, not NaN
    loss = np.asarray(remix.per_sample_loss(sure, actions, mask, bins))
    assert loss[0] < 1e-6 and loss[1] == 0.0


def test_domain_excess_keeps_absent_domains():
    proxy, ref = np.array([2.0, 1.0, 3.0]), np.array([1.0, 2.0, 1.0])
    out = remix.domain_excess(proxy, ref, np.array([0, 0, 2]), 3, np.array([0.0, 0.7, 0.0]))
    np.testing.assert_allclose(out, [0.0, 0.7, 2.0])  # the mean, clipped; domain 1 kept its value
    noisy = remix.domain_excess(
        np.array([3.0, 0.0]), np.array([1.5, 1.5]), np.array([0, 0]), 1, [0]
    )
    assert noisy[0] == 0.0  # noise around the reference earns no excess


def test_learning_image_size_caps_each_streamed_camera():
    man = {"stream": {"image_sizes": {"primary": [256, 320], "wrist": [32, 32]}, "seed": 3}}
    small = remix.at_image_size(man, (64, 64))
    assert small["stream"] == {"image_sizes": {"primary": [64, 64], "wrist": [32, 32]}, "seed": 3}
    assert man["stream"]["image_sizes"]["primary"] == [256, 320]  # the manifest is left as is
    off = {"stream": {"image_sizes": {"primary": [128, 128], "wrist": "off"}}}
    assert remix.at_image_size(off, (64, 48))["stream"]["image_sizes"] == {
        "primary": [64, 48],
        "wrist": "off",
    }
    assert remix.at_image_size(man, None) is man  # full: the manifest's own sizes


def test_the_defaults_are_the_settings_shown_to_give_good_weights():
    """`oxe mix learn` with no flags learns with the demo's settings (octo-mini, 800 + 800),
    not the quick dummy model that starved a good dataset there."""
    from click.testing import CliRunner

    from oxe_pipeline.app.cli import main
    from oxe_pipeline.app.demo_state import DEMO_LEARN_MODEL, DEMO_LEARN_STEPS

    cfg = remix.RemixConfig()
    assert (cfg.model, (cfg.reference_steps, cfg.proxy_steps)) == (
        DEMO_LEARN_MODEL,
        DEMO_LEARN_STEPS,
    )
    assert cfg.model != "dummy"
    text = CliRunner().invoke(main, ["mix", "learn", "--help"]).output
    assert "[default: octo-mini]" in text and "[default: 800; x>=1]" in text
    assert cfg.image_size == (64, 64) and "[default: 64x64]" in text
