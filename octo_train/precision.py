"""Matmul precision: what the transformer and the conv stem multiply in.

- float32: everything in float32 (the CPU default: exact and the same on every machine).
- bfloat16 on GPU/TPU: Flax's bfloat16 compute dtype (activations and matmul inputs bfloat16,
  float32 parameters; the accelerators accumulate in float32).
- bfloat16 on the CPU: "mixed" matmuls, ``mixed_dot_general``: both operands rounded to
  bfloat16, products accumulated and returned in float32, and the backward pass's two matmuls
  likewise (the cotangent rounded to bfloat16). Activations, norms, softmax and the optimizer
  stay float32: XLA's CPU backend runs bfloat16 elementwise work slower than float32, while a
  CPU with bfloat16 matrix units (AMX, AVX-512 BF16) runs the matmuls 1.3-4x faster
  (benchmarks/bench_train).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

BF16 = jnp.bfloat16
_MATMUL = (((1,), (0,)), ((), ()))  # [M, K] x [K, N]


@jax.custom_vjp
def mixed_matmul(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
    """a [M, K] x b [K, N] -> [M, N] float32, from bfloat16-rounded operands."""
    return lax.dot_general(
        a.astype(BF16), b.astype(BF16), _MATMUL, preferred_element_type=jnp.float32
    )


def _mixed_matmul_fwd(a, b):
    return mixed_matmul(a, b), (a, b)


def _mixed_matmul_bwd(residuals, g):
    a, b = residuals
    g16 = g.astype(BF16)
    da = lax.dot_general(
        g16, b.astype(BF16), (((1,), (1,)), ((), ())), preferred_element_type=jnp.float32
    )
    db = lax.dot_general(
        a.astype(BF16), g16, (((0,), (0,)), ((), ())), preferred_element_type=jnp.float32
    )
    return da.astype(a.dtype), db.astype(b.dtype)


mixed_matmul.defvjp(_mixed_matmul_fwd, _mixed_matmul_bwd)


def mixed_dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None):
    """``lax.dot_general``'s contract (as Flax's Dense and attention projections call it) through
    ``mixed_matmul`` where it is a plain contraction of lhs's last dims with rhs's first (every
    projection of the model: [..., K] x [K, ...]); anything else goes to ``lax.dot_general``."""
    (lhs_c, rhs_c), (lhs_b, rhs_b) = dimension_numbers
    n = len(lhs_c)
    plain = (
        not lhs_b
        and not rhs_b
        and tuple(lhs_c) == tuple(range(lhs.ndim - n, lhs.ndim))
        and tuple(rhs_c) == tuple(range(n))
    )
    if not plain:
        return lax.dot_general(
            lhs, rhs, dimension_numbers, precision, preferred_element_type=preferred_element_type
        )
    k = int(np.prod(lhs.shape[lhs.ndim - n :]))
    out = mixed_matmul(lhs.reshape(-1, k), rhs.reshape(k, -1))
    return out.reshape(lhs.shape[: lhs.ndim - n] + rhs.shape[n:])


def on_accelerator(platform: str | None) -> bool:
    """Whether the GPU/TPU code paths apply: ``platform`` ("cpu", "gpu", "tpu"; None: JAX's
    default backend) is not the CPU. Tests pass "gpu" to run those paths on the CPU."""
    return (platform or jax.default_backend()) != "cpu"


def resolve(compute_dtype: str, platform: str | None = None) -> tuple[object, object | None]:
    """A config's ``compute_dtype`` ("auto", "float32", "bfloat16") on ``platform`` (None: this
    backend; see ``on_accelerator``) -> (the Flax compute dtype, the dot_general to give the
    matmul layers, None for Flax's own)."""
    cpu = not on_accelerator(platform)
    if compute_dtype == "auto":
        compute_dtype = "float32" if cpu else "bfloat16"
    if compute_dtype == "float32":
        return jnp.float32, None
    return (jnp.float32, mixed_dot_general) if cpu else (BF16, None)
