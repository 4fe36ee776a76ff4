"""A tiny expression language for "where does this value come from" in a raw RLDS episode.

Standardizers (and user spec files) write their datasheet in it::

    action[0:3]                                  slice of a step feature (last axis)
    action/world_vector                          a whole feature, flattened to [T, d]
    observation/state[6]                         one column, kept as [T, 1]
    concat(action/world_vector, zeros(3))        side by side
    quat_to_euler(action[3:7])                   (x, y, z, w) -> (roll, pitch, yaw)
    wrap(delta(observation/state[3:6]))          next-step difference, wrapped to [-pi, pi)
    success                                      episode-level value, repeated per step

Every expression evaluates to float64 [T, d] (``delta`` yields [T - 1, d]). ``width`` says d from
the source's feature specs; ``refs`` lists the features an expression reads, so a standardizer
is validated against a source before any work starts. ``invert`` writes a value back into raw
arrays: the sample generator uses it to lay out canonical data in a dataset's raw format. The
functions (``concat``, ``delta``, ...) and ``ExprError`` are ``expr_functions``.

A name that is not a step feature is an episode-level feature, found by ``episode_field`` in
either layout a source may have: ``success`` reads kuka's top-level ``success`` as well as an
RLDS-template dataset's ``episode_metadata/success`` (``episode_metadata/success`` is accepted too
and finds the same two places).
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any

import numpy as np

from standardizers.expr_functions import FUNCTIONS, ExprError

__all__ = [  # the language's names (ExprError defined with the functions, which raise it too)
    "EPISODE_GROUP",
    "Call",
    "EvalContext",
    "Expr",
    "ExprError",
    "RawWriter",
    "Ref",
    "episode_field",
    "episode_field_paths",
    "feature_width",
    "parse",
    "source_widths",
]

_TOKEN = re.compile(
    r"\s*(?:(?P<num>-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z0-9_/.\-]*)|(?P<op>[()\[\],:]))"
)


# The group the RLDS builder template keeps a raw episode's features in; other sources keep them
# at the top level of the episode, beside ``steps`` (kuka's ``success``, fractal's ``aspects/...``).
EPISODE_GROUP = "episode_metadata"


def episode_field_paths(name: str) -> tuple[str, str]:
    """The two full flat paths an episode-level feature ``name`` can have in a raw episode, the
    name as written first: ``success`` -> (``success``, ``episode_metadata/success``)."""
    bare = name.removeprefix(EPISODE_GROUP + "/")
    grouped = f"{EPISODE_GROUP}/{bare}"
    return (name, grouped if name == bare else bare)


def episode_field(name: str, available) -> str | None:
    """The full path under which ``available`` (a source's episode specs or a parsed episode's
    metadata, keyed by full path) holds episode-level feature ``name``, in either layout; None
    when it has it in neither."""
    return next((p for p in episode_field_paths(name) if p in available), None)


@dataclasses.dataclass(frozen=True)
class Ref:
    """A step (or episode-level) feature, optionally sliced on its last axis."""

    path: str
    start: int | None = None
    stop: int | None = None
    index: int | None = None

    def __str__(self) -> str:
        if self.index is not None:
            return f"{self.path}[{self.index}]"
        if self.start is None and self.stop is None:
            return self.path
        return f"{self.path}[{'' if self.start is None else self.start}:{'' if self.stop is None else self.stop}]"

    def columns(self, full_width: int) -> slice:
        """The columns of the feature (``full_width`` wide) this reference reads."""
        if self.index is not None:
            i = self.index if self.index >= 0 else full_width + self.index
            return slice(i, i + 1)
        return slice(self.start, self.stop)

    def width(self, widths: dict[str, int | None]) -> int | None:
        full = widths.get(self.path)
        if full is None:
            return None
        sl = self.columns(full)
        n = len(range(*sl.indices(full)))
        if self.index is not None and not (-full <= self.index < full):
            raise ExprError(f"{self}: index out of range for {self.path} of width {full}")
        if n == 0:
            raise ExprError(f"{self}: empty slice of {self.path} (width {full})")
        return n

    def evaluate(self, ctx: EvalContext) -> np.ndarray:
        value = ctx.column(self.path)
        full = value.shape[1]
        sl = self.columns(full)
        if self.index is not None and not (-full <= self.index < full):
            raise ExprError(f"{self}: index out of range for {self.path} of width {full}")
        return value[:, sl]

    def invert(self, value: np.ndarray, raw: RawWriter) -> None:
        raw.write(self.path, self.columns, value)

    def refs(self) -> list[Ref]:
        return [self]


@dataclasses.dataclass(frozen=True)
class Call:
    """A function applied to sub-expressions (or numbers)."""

    fn: str
    args: tuple[Any, ...]

    def __str__(self) -> str:
        return f"{self.fn}({', '.join(str(a) for a in self.args)})"

    def refs(self) -> list[Ref]:
        out = []
        for a in self.args:
            if isinstance(a, (Ref, Call)):
                out.extend(a.refs())
        return out

    def width(self, widths: dict[str, int | None]) -> int | None:
        return FUNCTIONS[self.fn].width(self, widths)

    def evaluate(self, ctx: EvalContext) -> np.ndarray:
        return FUNCTIONS[self.fn].evaluate(self, ctx)

    def invert(self, value: np.ndarray, raw: RawWriter) -> None:
        inverse = FUNCTIONS[self.fn].invert
        if inverse is None:
            raise ExprError(f"{self}: {self.fn} cannot be inverted (the generator cannot write it)")
        inverse(self, value, raw)

    @property
    def shortens(self) -> bool:
        """True when the result has one row fewer than the episode (``delta``)."""
        return self.fn == "delta" or any(isinstance(a, Call) and a.shortens for a in self.args)


Expr = Ref | Call


class EvalContext:
    """The raw episode an expression reads: flat step arrays [T, ...] and episode metadata
    (keyed by full path; a name that is no step feature is looked up there, either layout)."""

    def __init__(self, steps: dict[str, np.ndarray], metadata: dict[str, Any], length: int):
        self.steps = steps
        self.metadata = metadata
        self.length = length

    def column(self, path: str) -> np.ndarray:
        if path not in self.steps:
            found = episode_field(path, self.metadata)
            if found is None:
                raise KeyError(path)
            v = np.asarray(self.metadata[found])
            return np.broadcast_to(
                v.reshape(1, -1).astype(np.float64), (self.length, max(v.size, 1))
            )
        v = np.asarray(self.steps[path])
        if v.dtype == object or v.dtype.kind in "SU":
            raise ExprError(f"{path} holds strings, not numbers")
        v = v.reshape(v.shape[0], -1) if v.ndim != 1 else v[:, None]
        return v.astype(np.float64)


class RawWriter:
    """Collects writes of the generator into raw step arrays [T, width] by path."""

    def __init__(self, length: int, widths: dict[str, int]):
        self.length = length
        self.widths = widths
        self.arrays: dict[str, np.ndarray] = {}

    def write(self, path: str, slicer, value: np.ndarray) -> None:
        width = self.widths[path]
        arr = self.arrays.setdefault(path, np.zeros((self.length, width)))
        arr[: value.shape[0], slicer(width)] = value


def parse(text: str) -> Expr:
    """Parse an expression string into a Ref/Call tree; ExprError says where it fails."""
    tokens = _tokenize(text)
    expr, pos = _parse_expr(tokens, 0, text)
    if pos != len(tokens):
        raise ExprError(f"{text!r}: unexpected {tokens[pos][1]!r} after {expr}")
    if not isinstance(expr, (Ref, Call)):
        raise ExprError(f"{text!r}: a bare number is not an expression (use const({expr}))")
    return expr


def _tokenize(text: str) -> list[tuple[str, str]]:
    tokens, pos = [], 0
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            raise ExprError(f"{text!r}: cannot read {text[pos:]!r}")
        kind = m.lastgroup
        tokens.append((kind, m.group(kind)))
        pos = m.end()
        while pos < len(text) and text[pos].isspace():
            pos += 1
    return tokens


def _parse_expr(tokens, pos, text):
    if pos >= len(tokens):
        raise ExprError(f"{text!r}: ends too early")
    kind, value = tokens[pos]
    if kind == "num":
        return (float(value) if "." in value or "e" in value.lower() else int(value)), pos + 1
    if kind != "name":
        raise ExprError(f"{text!r}: unexpected {value!r}")
    pos += 1
    if pos < len(tokens) and tokens[pos] == ("op", "("):
        if value not in FUNCTIONS:
            raise ExprError(f"{text!r}: unknown function {value!r}; known: {', '.join(FUNCTIONS)}")
        args, pos = [], pos + 1
        while True:
            if pos < len(tokens) and tokens[pos] == ("op", ")"):
                pos += 1
                break
            arg, pos = _parse_expr(tokens, pos, text)
            args.append(arg)
            if pos < len(tokens) and tokens[pos] == ("op", ","):
                pos += 1
        return Call(value, tuple(args)), pos
    if pos < len(tokens) and tokens[pos] == ("op", "["):
        return _parse_slice(value, tokens, pos + 1, text)
    return Ref(value), pos


def _parse_slice(path, tokens, pos, text):
    def int_at(p):
        if p < len(tokens) and tokens[p][0] == "num" and re.fullmatch(r"-?\d+", tokens[p][1]):
            return int(tokens[p][1]), p + 1
        return None, p

    start, pos = int_at(pos)
    if pos < len(tokens) and tokens[pos] == ("op", ":"):
        stop, pos = int_at(pos + 1)
        ref = Ref(path, start=start, stop=stop)
    elif start is not None:
        ref = Ref(path, index=start)
    else:
        raise ExprError(f"{text!r}: bad index after {path}")
    if pos >= len(tokens) or tokens[pos] != ("op", "]"):
        raise ExprError(f"{text!r}: missing ']' after {path}")
    return ref, pos + 1


def source_widths(step_specs: dict, episode_specs: dict) -> dict[str, int | None]:
    """Feature widths by every name an expression may use: step paths, then episode features
    under both names of ``episode_field_paths`` (a step feature wins a clash)."""
    widths = {p: feature_width(s.shape) for p, s in step_specs.items()}
    for path, spec in episode_specs.items():
        for name in episode_field_paths(path):
            widths.setdefault(name, feature_width(spec.shape))
    return widths


def feature_width(shape) -> int | None:
    """Flattened per-step width of a feature shape (``()`` -> 1, unknown dims -> None)."""
    if shape is None or any(d is None for d in shape):
        return None
    return int(math.prod(shape)) if shape else 1
