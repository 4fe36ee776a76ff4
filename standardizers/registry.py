"""The one registry of standardizers: name -> Standardizer or Rejection."""

from __future__ import annotations

from oxe_pipeline.core.errors import RejectedDatasetError, UnknownDatasetError
from standardizers.datasets import community, octo_magic_soup, octo_other, rejected
from standardizers.spec import Rejection, Standardizer

_ENTRIES: dict[str, Standardizer | Rejection] = {}


def _register(entry: Standardizer | Rejection) -> None:
    if entry.name in _ENTRIES:
        raise ValueError(f"standardizer {entry.name!r} registered twice")
    if isinstance(entry, Standardizer):
        entry.check_definition()
    _ENTRIES[entry.name] = entry


for _entry in [*octo_magic_soup.ALL, *octo_other.ALL, *community.ALL, *rejected.ALL]:
    _register(_entry)


def entries() -> dict[str, Standardizer | Rejection]:
    """Every known dataset name -> its Standardizer or Rejection, in registration order."""
    return dict(_ENTRIES)


def get(name: str) -> Standardizer:
    """The standardizer of ``name``.

    Raises UnknownDatasetError (with close matches) for a name no registry knows, and
    RejectedDatasetError with the curator's reason for a deliberately rejected dataset.
    """
    entry = _ENTRIES.get(name)
    if entry is None:
        import difflib

        close = difflib.get_close_matches(name, list(_ENTRIES), n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise UnknownDatasetError(
            f"unknown dataset {name!r}: no built-in standardizer{hint} "
            "(see `oxe datasets`, or pass your own with --spec FILE)"
        )
    if isinstance(entry, Rejection):
        raise RejectedDatasetError(
            f"dataset {name!r} is rejected ({entry.category}): {entry.reason}"
        )
    return entry
