"""What the CLI's verbs share: option parsing and JSON output."""

from __future__ import annotations

import json
import math
from typing import Any

import click


def parse_size(value: str | None, option: str = "--image-size") -> tuple[int, int] | None:
    """``--image-size`` text -> (h, w): "256" -> (256, 256), "224x288" -> (224, 288); None stays.
    A bad value is a usage error (exit 2) naming ``option``."""
    if value is None:
        return None
    text = value.lower().replace(" ", "")
    try:
        if "x" in text:
            h, w = (int(v) for v in text.split("x", 1))
        else:
            h = w = int(text)
    except ValueError:
        raise click.BadParameter(
            f"{value!r}: use N or HxW, e.g. 256 or 224x288", param_hint=option
        ) from None
    if h < 8 or w < 8:
        raise click.BadParameter(f"{value!r}: images must be at least 8x8", param_hint=option)
    return h, w


def parse_overrides(items) -> dict:
    """``--set KEY=VALUE`` items -> {key: value}, each value parsed as JSON when it parses."""
    out = {}
    for item in items:
        if "=" not in item:
            raise click.BadParameter(f"{item!r}: use KEY=VALUE")
        key, value = item.split("=", 1)
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


def _json_ready(value: Any) -> Any:
    """NaN and infinities are not JSON: they become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    return value


def echo_json(doc: Any) -> None:
    """Print ``doc`` as indented JSON on stdout (progress bars go to stderr)."""
    click.echo(json.dumps(_json_ready(doc), indent=2, default=str))


def workers_option(help_text: str):
    """The ``--workers N`` option (processes of this machine, default 1) of a command."""
    return click.option(
        "--workers", type=click.IntRange(min=1), default=1, show_default=True, help=help_text
    )


# the JAX verbs' help ends with this (their process restarts once with a faster allocator)
ALLOCATOR_NOTE = (
    "On Linux this command restarts itself once with a faster host allocator for XLA's buffers "
    "(tcmalloc where installed, else glibc's huge pages); OXE_ALLOCATOR=system keeps the "
    "system one, and a preloaded allocator or sanitizer of your own (LD_PRELOAD) is kept."
)
