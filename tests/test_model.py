"""The Octo model: attention rules, sizes, the diffusion head."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from octo_train import diffusion
from octo_train.attention import (
    OBS,
    READOUT,
    TASK,
    attention_chunks,
    attention_mask,
    blockwise_attention,
    structural_mask,
)
from octo_train.config import model_config
from octo_train.learner import dummy_inputs
from octo_train.model import ModelSpec, Octo, count_params, token_layout

SPEC = ModelSpec((("primary", (256, 256)), ("wrist", (128, 128))), 2, 4, 7, 512)


def test_token_counts_follow_the_report():
    layout = token_layout(SPEC, model_config("octo-small", goal_fusion="late"))
    counts = {g: c for g, _, _, c in layout}
    assert counts["obs_primary_0"] == 256 and counts["obs_wrist_0"] == 64  # 16x16 patches
    assert counts["goal_primary"] == 256 and counts["readout_1"] == 1


def test_early_fusion_adds_no_goal_token():
    """Octo's released models: 2 steps x (256 + 64 + 1) = 642 observation and readout tokens,
    no goal tokens; only the language tokens come before them."""
    cfg = model_config("octo-small")
    assert cfg.goal_fusion == "early"  # the default
    layout = token_layout(SPEC, cfg)
    kinds = {k: sum(c for _, kk, _, c in layout if kk == k) for k in (TASK, OBS, READOUT)}
    assert kinds[OBS] + kinds[READOUT] == 642 and kinds[TASK] == cfg.language_tokens
    assert not any(g.startswith("goal_") for g, *_ in layout)


@pytest.mark.parametrize("fusion", ["early", "late"])
@pytest.mark.parametrize("window", [1, 3])
def test_blockwise_attention_equals_full_attention(fusion, window):
    """Each query block sees only the keys before its end, and the result is the full masked
    attention's (random padding included)."""
    spec = ModelSpec((("primary", (32, 32)), ("wrist", (16, 16))), window, 4, 7, 8)
    layout = token_layout(spec, model_config("dummy", goal_fusion=fusion))
    chunks = attention_chunks(layout)
    n = sum(c for *_, c in layout)
    assert chunks[0][0] == 0 and chunks[-1][1:] == (n, n)
    assert all(a < b <= e for a, b, e in chunks) and len(chunks) == window + 1
    rng = np.random.default_rng(window)
    q, k, v = (jnp.asarray(rng.normal(size=(3, n, 2, 8)), jnp.float32) for _ in range(3))
    mask = attention_mask(structural_mask(layout), jnp.asarray(rng.random((3, n)) > 0.3))
    full = jax.nn.dot_product_attention(q, k, v, mask=mask)
    np.testing.assert_allclose(
        blockwise_attention(q, k, v, mask=mask, chunks=chunks), full, atol=1e-5
    )


def test_attention_mask_obeys_every_rule():
    layout = [
        ("language", TASK, -1, 1),
        ("goal", TASK, -1, 2),
        ("obs_0", OBS, 0, 2),
        ("readout_0", READOUT, 0, 1),
        ("obs_1", OBS, 1, 2),
        ("readout_1", READOUT, 1, 1),
    ]
    m = structural_mask(layout)
    kinds = np.concatenate([[k] * c for _, k, _, c in layout])
    steps = np.concatenate([[t] * c for _, _, t, c in layout])
    n = len(kinds)
    for q in range(n):
        for k in range(n):
            if q == k:
                want = True
            elif kinds[k] == READOUT:
                want = False  # nothing attends to readouts
            elif kinds[q] == TASK:
                want = kinds[k] == TASK  # task -> task only
            else:  # observation or readout: task, and observations at the same or earlier step
                want = kinds[k] == TASK or (kinds[k] == OBS and steps[k] <= steps[q])
            assert m[q, k] == want, (q, k)
    # padding: an invalid key is masked for everyone but itself
    valid = jnp.ones((1, n), bool).at[0, 3].set(False)  # one obs_0 token missing
    full = np.asarray(attention_mask(m, valid))[0, 0]
    assert not full[np.arange(n) != 3, 3].any() and full[3, 3]


def _params(size, **overrides):
    model = Octo(model_config(size, **overrides), SPEC)
    inputs = dummy_inputs(SPEC)
    return jax.eval_shape(
        lambda: model.init(
            jax.random.PRNGKey(0), inputs, jnp.zeros((1, 2, 28)), jnp.zeros((1, 2), jnp.int32)
        )
    )["params"]


def _n_params(size, **overrides):
    model = Octo(model_config(size, **overrides), SPEC)
    inputs = dummy_inputs(SPEC)
    shapes = jax.eval_shape(
        lambda: model.init(
            jax.random.PRNGKey(0), inputs, jnp.zeros((1, 2, 28)), jnp.zeros((1, 2), jnp.int32)
        )
    )
    return count_params(shapes["params"])


@pytest.mark.parametrize("size, reported", [("octo-small", 27e6), ("octo-base", 93e6)])
def test_parameter_counts_match_the_report(size, reported):
    """Counted: every trainable parameter (tokenizers, position embeddings, transformer, head);
    the frozen text encoder is not part of the model, as the report's counts exclude T5."""
    n = _n_params(size, goal_fusion="late")
    assert abs(n - reported) / reported < 0.05, n


@pytest.mark.parametrize("size", ["octo-tiny", "octo-small"])
def test_early_fusion_parameters_are_late_fusion_without_goal_tokenizers(size):
    """Early fusion drops each camera's goal tokenizer and goal position embedding and widens the
    first convolution of each observation stem from 3 to 6 input channels; nothing else."""
    early, late = _params(size), _params(size, goal_fusion="late")
    goal_only = [k for k in late if k.startswith(("goal_", "pos_goal_"))]
    assert goal_only and not any(k.startswith(("goal_", "pos_goal_")) for k in early)
    assert set(early) == set(late) - set(goal_only)
    first_conv = model_config(size).stem_channels[0]
    extra = 2 * 3 * 3 * 3 * first_conv  # 2 cameras x 3x3 kernel x 3 more channels x outputs
    removed = count_params({k: late[k] for k in goal_only})
    assert count_params(early) == count_params(late) - removed + extra
    kernel = early["obs_primary_tokenizer"]["Conv_0"]["kernel"]
    assert kernel.shape == (3, 3, 6, first_conv)


def test_cosine_schedule_and_sampling_shapes():
    s = diffusion.cosine_schedule(20)
    assert (
        s["alpha_bars"][0] > 0.99
        and s["alpha_bars"][-1] < 0.01
        and (np.diff(s["alpha_bars"]) < 0).all()
    )
    x = diffusion.sample(lambda x, k: jnp.zeros_like(x), (2, 3, 8), jax.random.PRNGKey(0), s, 20)
    assert x.shape == (2, 3, 8) and bool(jnp.all(jnp.abs(x) <= diffusion.MAX_ACTION))


def test_diffusion_loss_is_masked():
    s = diffusion.cosine_schedule(20)
    actions = jnp.ones((2, 2, 4, 7))
    mask = jnp.zeros((2, 2, 4, 7), bool)
    loss = diffusion.diffusion_loss(
        lambda x, k: jnp.full_like(x, 100.0), actions, mask, jax.random.PRNGKey(0), s, 20
    )
    assert float(loss) == 0.0  # nothing counts when everything is padding


SMALL = ModelSpec((("primary", (32, 32)), ("wrist", (32, 32))), 2, 4, 7, 16)


@pytest.fixture(scope="module", params=["early", "late"])
def readouts(request):
    """f(inputs, params=None) -> readout embeddings [B, W, D] of a random 2-layer model (two
    layers, so a forbidden path through an intermediate token would show), with each goal
    fusion: the attention rules hold for both."""
    model = Octo(model_config("dummy", layers=2, goal_fusion=request.param), SMALL)
    rng = np.random.default_rng(0)
    base = {k: np.array(v) for k, v in dummy_inputs(SMALL, batch=2).items()}
    for k in base:
        if "image" in k and "pad_mask" not in k:
            base[k] = rng.integers(0, 255, base[k].shape, dtype=np.uint8)
    base["task/language_embedding"] = rng.normal(size=(2, 16)).astype(np.float32)
    params = model.init(
        jax.random.PRNGKey(0), base, jnp.zeros((2, 2, 28)), jnp.zeros((2, 2), jnp.int32)
    )["params"]
    embed = jax.jit(lambda p, x: model.apply({"params": p}, x, method=Octo.embed))

    def f(changes=None, p=None):
        return np.asarray(embed(p or params, {**base, **(changes or {})}))

    f.base, f.params, f.rng = base, params, rng
    return f


def _noise(f, key, t=None):
    x = f.base[key].copy()
    new = f.rng.integers(0, 255, x.shape, dtype=np.uint8)
    if t is None:
        return new
    x[:, t] = new[:, t]
    return x


def _same(a, b):
    return np.allclose(a, b, atol=1e-6)


def test_readouts_see_only_the_present_and_the_past(readouts):
    ref = readouts()
    out = readouts({"observation/image_primary": _noise(readouts, "observation/image_primary", 1)})
    assert _same(out[:, 0], ref[:, 0]) and not _same(out[:, 1], ref[:, 1])
    out = readouts({"observation/image_wrist": _noise(readouts, "observation/image_wrist", 0)})
    assert not _same(out[:, 0], ref[:, 0]) and not _same(out[:, 1], ref[:, 1])


def test_nothing_attends_to_readouts(readouts):
    p = jax.tree_util.tree_map(lambda x: x, readouts.params)
    p["readout_tokens"] = p["readout_tokens"].at[1].add(5.0)  # change the second readout token
    ref, out = readouts(), readouts(p=p)
    assert _same(out[:, 0], ref[:, 0])  # not seen by readout 0, nor by any token readout 0 sees
    assert not _same(out[:, 1], ref[:, 1])  # (it does see itself)


@pytest.mark.parametrize(
    "masked, key, t",
    [
        (
            {"observation/pad_mask_dict/image_wrist": np.zeros((2, 2), bool)},
            "observation/image_wrist",
            None,
        ),
        ({"task/pad_mask_dict/image_primary": np.zeros(2, bool)}, "task/image_primary", None),
        (
            {"observation/timestep_pad_mask": np.array([[False, True]] * 2)},
            "observation/image_primary",
            0,
        ),
        (
            {"task/pad_mask_dict/language_instruction": np.zeros(2, bool)},
            "task/language_embedding",
            None,
        ),
    ],
    ids=["missing_camera", "missing_goal_image", "padded_history_step", "missing_language"],
)
def test_padding_has_no_effect(readouts, masked, key, t):
    if key == "task/language_embedding":
        changed = readouts.rng.normal(size=(2, 16)).astype(np.float32)
    else:
        changed = _noise(readouts, key, t)
    assert not _same(readouts({key: changed}), readouts())  # unmasked, the input matters ...
    assert _same(readouts({**masked, key: changed}), readouts(masked))  # ... masked, it does not
