"""A dataset deliberately not standardized: the registry's other kind of entry."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Rejection:
    """A dataset deliberately not standardized, with the reason a curator needs.

    category: ``no_images`` | ``not_eef`` (joint-space / navigation actions that do not map to
    EEF deltas) | ``broken`` (known-broken raw data) | ``unusable`` (other).
    """

    name: str
    category: str
    reason: str
    sources: tuple[str, ...] = ()
    action_encoding: str | None = None
