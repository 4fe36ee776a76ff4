"""The GPU/TPU code paths, run on the CPU: the model takes an accelerator's branches when its
``platform`` says "gpu" (``Learner(..., platform="gpu")``, ``Octo.platform``), whatever JAX's
backend is, so the first GPU run is not their first run. Each is checked against the CPU path on
the same parameters and batch:

- attention through ``jax.nn.dot_product_attention`` (the accelerator's call, with the same
  query blocks, layout and mask as on a GPU) against the CPU's explicit einsums, float32: loss
  within 1e-5 relative, gradients within 1e-5 (relative L2 and largest element): the same
  arithmetic in another order, so only float32 rounding (measured 4e-7) may differ. On a GPU
  the call runs JAX's default implementation (XLA's, compiled for the device); cuDNN's flash
  kernel (``implementation="cudnn"``) needs a GPU ("cuDNN is not detected" on the CPU), so
  that kernel itself is not run here.
- the whole model in bfloat16 (Flax's compute dtype, the accelerator's "auto") against float32:
  loss within 2e-2 relative, gradients within 5e-2 relative L2. bfloat16 keeps 8 bits of
  mantissa (a rounding step of 2^-8 = 0.4%); activations and cotangents are rounded at every
  layer of the forward and backward pass (measured: loss 3e-4, gradients 1.4e-2).
- rematerialization (``remat``) against none: within 1e-6 relative (measured identical): the
  backward pass recomputes the same forward.
- FSDP-sharded parameters on 2 host devices (a subprocess with
  ``--xla_force_host_platform_device_count=2``) against replicated ones after 3 train steps on
  the accelerator's attention with remat: within 1e-5 (only the gradient all-reduce's summation
  order differs).

The conv stem's own platform branch (``stem.StridedConv``: ``lax.conv_general_dilated`` off the
CPU) still follows JAX's backend: here it runs its CPU matmul form.
"""

from __future__ import annotations

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from parallel_worker import ONE_CAMERA, fixed_batch
from test_parallel import TIMEOUT_S, WORKER, _env

from octo_train import precision
from octo_train.config import TrainConfig, model_config
from octo_train.learner import Learner
from octo_train.model import Octo


def _flat(tree) -> np.ndarray:
    return np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(tree)])


@pytest.fixture(scope="module")
def case():
    """Fresh dummy-model parameters (host copies) and a fixed batch of 4 with random images."""
    learner = Learner(model_config("dummy", compute_dtype="float32"), ONE_CAMERA, TrainConfig())
    params = jax.device_get(learner.init()[0])
    return params, fixed_batch(ONE_CAMERA, 4)


def loss_and_grads(case, platform: str, **overrides) -> tuple[float, np.ndarray]:
    """The diffusion loss of the case's parameters and batch (fixed noise) on ``platform``'s
    code paths, with model settings ``overrides`` -> (loss, every gradient flattened)."""
    params, batch = case
    cfg = model_config("dummy", **{"compute_dtype": "float32", **overrides})
    learner = Learner(cfg, ONE_CAMERA, TrainConfig(), platform=platform)
    loss, grads = jax.jit(jax.value_and_grad(learner.eval_step))(
        params, *batch, jax.random.PRNGKey(7)
    )
    return float(loss), _flat(grads)


@pytest.fixture(scope="module")
def cpu_float32(case):
    """The reference: the CPU's paths in float32."""
    return loss_and_grads(case, "cpu")


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_the_platform_picks_the_branches():
    """ "gpu" takes the accelerator's: Flax's bfloat16 dtype for "auto" and "bfloat16", the
    fused attention call; "cpu" the CPU's: float32 for "auto", mixed matmuls for "bfloat16"."""
    assert precision.resolve("auto", "gpu") == (jnp.bfloat16, None)
    assert precision.resolve("bfloat16", "gpu") == (jnp.bfloat16, None)
    assert precision.resolve("float32", "gpu") == (jnp.float32, None)
    assert precision.resolve("auto", "cpu") == (jnp.float32, None)
    assert precision.resolve("bfloat16", "cpu") == (jnp.float32, precision.mixed_dot_general)
    assert precision.on_accelerator("tpu") and not precision.on_accelerator("cpu")
    for platform, fused, dtype in (("gpu", True, jnp.bfloat16), ("cpu", False, jnp.float32)):
        model = Octo(model_config("dummy"), ONE_CAMERA, platform)
        (block_fused, block_dtype), _ = model.init_with_output(
            jax.random.PRNGKey(0), method=lambda m: (m.blocks[0].fused, m.blocks[0].dtype)
        )
        assert block_fused is fused and block_dtype == dtype


def test_fused_attention_matches_the_cpu_einsums(case, cpu_float32):
    loss, grads = loss_and_grads(case, "gpu")
    ref_loss, ref_grads = cpu_float32
    assert abs(loss - ref_loss) <= 1e-5 * abs(ref_loss)
    assert _relative(grads, ref_grads) <= 1e-5
    assert np.abs(grads - ref_grads).max() <= 1e-5 * np.abs(ref_grads).max()


def test_whole_model_bfloat16_tracks_float32(case, cpu_float32):
    loss, grads = loss_and_grads(case, "gpu", compute_dtype="auto")  # the accelerator's default
    ref_loss, ref_grads = cpu_float32
    assert abs(loss - ref_loss) <= 2e-2 * abs(ref_loss)
    assert _relative(grads, ref_grads) <= 5e-2
    assert loss != ref_loss  # it did run in bfloat16


def test_remat_recomputes_the_same_gradients(case, cpu_float32):
    loss, grads = loss_and_grads(case, "cpu", remat=True)
    ref_loss, ref_grads = cpu_float32
    assert abs(loss - ref_loss) <= 1e-6 * abs(ref_loss)
    assert _relative(grads, ref_grads) <= 1e-6


def test_fsdp_sharded_parameters_train_like_replicated_ones():
    out = subprocess.run(
        [sys.executable, WORKER, "fsdp-params", "gpu"],
        env=_env(2),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=True,
    )
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["devices"] == 2 and r["sharded_leaves"] > 0
    assert r["max_diff"] <= 1e-5, r
    # only biases that cannot change the output are left out, and most leaves are compared
    assert all(name.endswith("['bias']") for name in r["noise_leaves"]), r["noise_leaves"]
    assert r["compared_leaves"] > 10 * len(r["noise_leaves"])
