"""Mixed-precision matmuls: bfloat16 operands, float32 accumulation, forward and backward."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from octo_train import precision
from octo_train.config import TrainConfig, model_config
from octo_train.learner import Learner, dummy_inputs
from octo_train.model import ModelSpec

BF16_EPS = 2.0**-8  # bfloat16's relative rounding step


@settings(max_examples=20, deadline=None)
@given(
    m=st.integers(1, 33),
    k=st.integers(1, 70),
    n=st.integers(1, 17),
    scale=st.sampled_from([1e-3, 1.0, 1e3]),
    seed=st.integers(0, 2**16),
)
def test_mixed_matmul_is_the_product_of_rounded_operands(m, k, n, scale, seed):
    ka, kb = jax.random.split(jax.random.PRNGKey(seed))
    a = scale * jax.random.normal(ka, (m, k))
    b = jax.random.normal(kb, (k, n))
    out = precision.mixed_matmul(a, b)
    assert out.dtype == jnp.float32 and out.shape == (m, n)
    exact = np.asarray(a, np.float64) @ np.asarray(b, np.float64)
    bound = 2 * BF16_EPS * (np.abs(np.asarray(a)) @ np.abs(np.asarray(b))) + 1e-30
    assert np.all(np.abs(np.asarray(out) - exact) <= bound)


def test_mixed_matmul_gradients_are_close_to_float32():
    ka, kb, kg = jax.random.split(jax.random.PRNGKey(0), 3)
    a, b = jax.random.normal(ka, (40, 24)), jax.random.normal(kb, (24, 12))
    w = jax.random.normal(kg, (40, 12))

    def grads(matmul):
        return jax.grad(lambda a, b: jnp.sum(w * matmul(a, b)), argnums=(0, 1))(a, b)

    for mixed, exact in zip(grads(precision.mixed_matmul), grads(jnp.matmul), strict=True):
        assert mixed.dtype == jnp.float32
        rel = float(jnp.linalg.norm(mixed - exact) / jnp.linalg.norm(exact))
        assert rel < 4 * BF16_EPS, rel


def test_mixed_dot_general_serves_flax_projections_of_any_rank():
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 5, 12))
    for layer in (
        nn.DenseGeneral((3, 4), dot_general=precision.mixed_dot_general),  # [.., K] x [K, h, d]
        nn.DenseGeneral(6, axis=(-2, -1), dot_general=precision.mixed_dot_general),
    ):
        params = layer.init(jax.random.PRNGKey(1), x)
        exact = layer.clone(dot_general=None).apply(params, x)
        mixed = layer.apply(params, x)
        assert mixed.shape == exact.shape and mixed.dtype == jnp.float32
        assert float(jnp.abs(mixed - exact).max()) < 0.05 * float(jnp.abs(exact).max())


def test_resolve_picks_mixed_matmuls_for_bfloat16_on_the_cpu():
    if jax.default_backend() != "cpu":
        pytest.skip("the CPU rule; accelerators take Flax's bfloat16 dtype")
    assert precision.resolve("auto") == (jnp.float32, None)
    assert precision.resolve("float32") == (jnp.float32, None)
    assert precision.resolve("bfloat16") == (jnp.float32, precision.mixed_dot_general)


def test_a_bfloat16_train_step_tracks_the_float32_one():
    spec = ModelSpec((("primary", (32, 32)),), 2, 4, 7, 16)
    rng = np.random.default_rng(0)
    inputs = {k: np.array(v) for k, v in dummy_inputs(spec, 4).items()}
    inputs["observation/image_primary"] = rng.integers(0, 255, (4, 2, 32, 32, 3), np.uint8)
    actions = rng.normal(size=(4, 2, 4, 7)).astype(np.float32)
    mask = np.ones(actions.shape, bool)
    losses = {}
    for dtype in ("float32", "bfloat16"):
        learner = Learner(model_config("dummy", compute_dtype=dtype), spec, TrainConfig())
        params, opt = learner.init()
        out = []
        for step in range(3):
            params, opt, m = learner.train_step(params, opt, step, inputs, actions, mask)
            out.append(float(m["loss"]))
        losses[dtype] = np.array(out)
    np.testing.assert_allclose(losses["bfloat16"], losses["float32"], rtol=0.02)
