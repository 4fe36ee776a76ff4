"""The functions an expression (``expr``) may call, one registry: each with its width rule, its
evaluation and, where there is one, its inverse (the sample generator writes through it). A
function sees its call (``call.args``: sub-expressions, which have ``width``, ``evaluate`` and
``invert``, or numbers) and the widths, the episode (``EvalContext``) or the raw writer.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from standardizers import rotations


class ExprError(ValueError):
    """A malformed expression, or one that does not fit the source's features."""


@dataclasses.dataclass(frozen=True)
class _Fn:
    width: Any
    evaluate: Any
    invert: Any
    doc: str


def _is_number(a: Any) -> bool:
    return isinstance(a, (int, float))


def _sub(call, i: int = 0):
    a = call.args[i]
    if _is_number(a):
        raise ExprError(f"{call}: argument {i + 1} must be a feature or expression, got {a!r}")
    return a


def _num(call, i: int) -> float:
    a = call.args[i]
    if not _is_number(a):
        raise ExprError(f"{call}: argument {i + 1} must be a number")
    return float(a)


def _same_width(call, widths):
    return _sub(call).width(widths)


def _fixed_width(n):
    def width(call, widths):
        w = _sub(call).width(widths)
        if w is not None and w != n[0]:
            raise ExprError(f"{call}: needs width {n[0]}, got {w}")
        return n[1]

    return width


def _concat_width(call, widths):
    total = 0
    for a in call.args:
        if _is_number(a):
            raise ExprError(f"{call}: concat takes expressions only")
        w = a.width(widths)
        if w is None:
            return None
        total += w
    return total


def _concat_eval(call, ctx):
    parts = [a.evaluate(ctx) for a in call.args]
    n = min(p.shape[0] for p in parts)
    return np.concatenate([p[:n] for p in parts], axis=1)


def _concat_invert(call, value, raw):
    offset = 0
    for a in call.args:
        w = a.width(raw.widths)
        a.invert(value[:, offset : offset + w], raw)
        offset += w


def _zeros_eval(call, ctx):
    return np.zeros((ctx.length, int(_num(call, 0))))


def _const_eval(call, ctx):
    n = int(_num(call, 1)) if len(call.args) > 1 else 1
    return np.full((ctx.length, n), _num(call, 0))


def _nothing(call, value, raw):
    return None


def _delta_eval(call, ctx):
    x = _sub(call).evaluate(ctx)
    return x[1:] - x[:-1]


def _delta_invert(call, value, raw):
    # value[t] = x[t+1] - x[t]; the last row has no successor. Start from what is already
    # written there (e.g. the proprio pose), so both stay consistent.
    child = _sub(call)
    start = np.zeros((1, value.shape[1]))
    path = getattr(child, "path", None)  # a feature reference (a Ref), not a call
    if path in raw.arrays:
        start = raw.arrays[path][0:1, child.columns(raw.widths[path])]
    steps = value[: raw.length - 1]
    child.invert(np.concatenate([start, start + np.cumsum(steps, axis=0)]), raw)


FUNCTIONS: dict[str, _Fn] = {
    "concat": _Fn(_concat_width, _concat_eval, _concat_invert, "side-by-side columns"),
    "zeros": _Fn(lambda c, w: int(_num(c, 0)), _zeros_eval, _nothing, "zeros(n): n zero columns"),
    "const": _Fn(
        lambda c, w: int(_num(c, 1)) if len(c.args) > 1 else 1,
        _const_eval,
        _nothing,
        "const(v[, n]): n columns of v",
    ),
    "quat_to_euler": _Fn(
        _fixed_width((4, 3)),
        lambda c, ctx: rotations.quat_to_euler(_sub(c).evaluate(ctx)),
        lambda c, v, raw: _sub(c).invert(rotations.euler_to_quat(v), raw),
        "quaternion (x, y, z, w) -> euler (roll, pitch, yaw)",
    ),
    "axis_angle_to_euler": _Fn(
        _fixed_width((3, 3)),
        lambda c, ctx: rotations.axis_angle_to_euler(_sub(c).evaluate(ctx)),
        None,
        "rotation vector -> euler (roll, pitch, yaw)",
    ),
    "delta": _Fn(_same_width, _delta_eval, _delta_invert, "x[t+1] - x[t]; one row fewer"),
    "wrap": _Fn(
        _same_width,
        lambda c, ctx: rotations.wrap_angle(_sub(c).evaluate(ctx)),
        lambda c, v, raw: _sub(c).invert(v, raw),
        "angles wrapped to [-pi, pi)",
    ),
    "neg": _Fn(
        _same_width,
        lambda c, ctx: -_sub(c).evaluate(ctx),
        lambda c, v, raw: _sub(c).invert(-v, raw),
        "negation",
    ),
    "scale": _Fn(
        _same_width,
        lambda c, ctx: _sub(c).evaluate(ctx) * _num(c, 1),
        lambda c, v, raw: _sub(c).invert(v / _num(c, 1), raw),
        "scale(x, k): x * k",
    ),
}
