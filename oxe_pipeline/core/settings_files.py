"""The small settings files users write (standardizer specs, mixtures): TOML or YAML in, a
plain dict out, checked key by key so a typo gets the closest valid key."""

from __future__ import annotations

import difflib
import os
import tomllib
from typing import Any

from oxe_pipeline.core.errors import SpecError

YAML_EXTENSIONS = (".yaml", ".yml")


def load_table(path: str, what: str, *, toml_by_default: bool = False) -> Any:
    """Parse a .toml / .yaml / .yml file -> its data. ``what`` names the file in errors ("spec
    file", "mixture file"); with ``toml_by_default`` any other extension is read as TOML, else
    it is refused. Raises SpecError on an unknown extension or a parse error."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".toml", *YAML_EXTENSIONS) and not toml_by_default:
        raise SpecError(f"{what} {path}: use .toml, .yaml or .yml")
    try:
        if ext in YAML_EXTENSIONS:
            import yaml

            with open(path) as f:
                return yaml.safe_load(f)
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise SpecError(f"{what} {path}: cannot read it: {exc}") from None
    except Exception as exc:  # tomllib, yaml and decoding errors alike
        raise SpecError(f"{what} {path} does not parse: {exc}") from None


def check_keys(table: dict, allowed: set[str], where: str) -> None:
    """Raise SpecError for the first key of ``table`` not in ``allowed``, naming the closest
    valid one (or listing them all)."""
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, sorted(allowed), n=1)
            hint = (
                f"; did you mean {close[0]!r}?"
                if close
                else f"; valid keys: {', '.join(sorted(allowed))}"
            )
            raise SpecError(f"{where}: unknown key {key!r}{hint}")
