"""The conv stem: its stride-2 convolution as a matmul over patches equals Flax's convolution."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from octo_train.precision import mixed_dot_general
from octo_train.stem import ConvStem, StridedConv, scale_image


@settings(max_examples=12, deadline=None)
@given(
    h=st.integers(1, 9),
    w=st.integers(1, 9),
    c=st.integers(1, 4),
    seed=st.integers(0, 2**16),
)
def test_strided_conv_equals_flax_conv_on_every_size(h, w, c, seed):
    x = jax.random.normal(jax.random.PRNGKey(seed), (2, h, w, c))
    ref = nn.Conv(3, (3, 3), strides=(2, 2), padding="SAME")
    params = ref.init(jax.random.PRNGKey(1), x)
    ours = StridedConv(3).apply(params, x)  # the same parameters, by name and shape
    want = ref.apply(params, x)
    assert ours.shape == want.shape == (2, -(-h // 2), -(-w // 2), 3)
    np.testing.assert_allclose(ours, want, rtol=1e-5, atol=1e-5)


def test_the_accelerator_convolution_forced_on_the_cpu_equals_the_matmul_path():
    """platform="gpu" takes lax.conv_general_dilated (the accelerator's path) on the CPU: the
    same values and gradients as the CPU's matmul over patches, within float32 rounding."""
    x = jax.random.normal(jax.random.PRNGKey(3), (2, 7, 8, 3))
    params = StridedConv(4).init(jax.random.PRNGKey(1), x)

    def run(platform):
        conv = StridedConv(4, platform=platform)
        return conv.apply(params, x), jax.grad(lambda p: jnp.sum(conv.apply(p, x) ** 2))(params)

    (y_gpu, g_gpu), (y_cpu, g_cpu) = run("gpu"), run("cpu")
    np.testing.assert_allclose(y_gpu, y_cpu, rtol=1e-5, atol=1e-5)
    for a, b in zip(jax.tree.leaves(g_gpu), jax.tree.leaves(g_cpu), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_strided_conv_gradients_equal_flax_conv():
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 8, 6, 5))
    ref = nn.Conv(4, (3, 3), strides=(2, 2), padding="SAME")
    params = ref.init(jax.random.PRNGKey(1), x)

    def loss(module):
        return jax.grad(lambda p, x: jnp.sum(jnp.sin(module.apply(p, x))), argnums=(0, 1))

    (gp_ours, gx_ours), (gp_ref, gx_ref) = loss(StridedConv(4))(params, x), loss(ref)(params, x)
    np.testing.assert_allclose(gx_ours, gx_ref, rtol=1e-4, atol=1e-5)
    for a, b in zip(jax.tree.leaves(gp_ours), jax.tree.leaves(gp_ref), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_stem_makes_patch_tokens_and_mixed_matmuls_stay_close():
    img = np.random.default_rng(0).integers(0, 255, (2, 32, 48, 6), dtype=np.uint8)
    stem = ConvStem((8, 16), 12)
    params = stem.init(jax.random.PRNGKey(0), img)
    tokens = stem.apply(params, img)
    assert tokens.shape == (2, (32 // 4) * (48 // 4), 12) and tokens.dtype == jnp.float32
    mixed = ConvStem((8, 16), 12, dot_general=mixed_dot_general).apply(params, img)
    scale = float(jnp.abs(tokens).max())
    assert float(jnp.abs(mixed - tokens).max()) < 0.03 * scale  # bfloat16 operands: ~3 digits


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_scale_image_maps_pixels_to_minus_one_one(dtype):
    img = np.array([0, 255], np.uint8) if dtype == np.uint8 else np.array([-1.0, 1.0], dtype)
    np.testing.assert_allclose(scale_image(jnp.asarray(img)), [-1.0, 1.0])
