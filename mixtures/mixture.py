"""Mixtures as data: which datasets, with which multipliers, under which curation rules.

A mixture is a small TOML (or YAML) file::

    name = "my_mix"
    balance = true                 # share = multiplier x transitions, normalized (Octo's default)
    rules = ["require_images", "require_eef_delta"]

    [filters]                      # optional: keep only datasets that match
    action_encoding = "eef_delta"
    has_language = true
    has_wrist = false
    exclude_qa = ["duplicate", "idle"]   # leave out episodes `oxe qa` flagged (no data rewritten)
    trim_idle = true               # and drop the idle steps of the episodes kept

    [[datasets]]
    name = "bridge_dataset"
    multiplier = 1.0
    diverse = true                 # the report's "more diverse" flag: doubles the multiplier

    [stream]                       # optional stream settings copied into the manifest
    window = 2
    action_horizon = 4

Named mixtures live in ``mixtures/named/`` (Octo's, generated from its code by
scripts/build_mixtures.py). ``load_mixture`` takes a name or a file path.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import os
from typing import Any

from oxe_pipeline.core.errors import SpecError
from oxe_pipeline.core.settings_files import check_keys, load_table
from oxe_pipeline.stats import qa

NAMED_DIR = os.path.join(os.path.dirname(__file__), "named")

# The Octo report's curation rules (section "Training data"), as named options.
RULES = {
    "require_images": "drop datasets with no image stream",
    "require_eef_delta": "drop datasets whose actions are not end-effector deltas",
}
FILTER_KEYS = {"action_encoding", "has_language", "has_wrist", "exclude_qa", "trim_idle"}
TOP_KEYS = {"name", "description", "source", "balance", "rules", "filters", "datasets", "stream"}
ENTRY_KEYS = {"name", "multiplier", "diverse"}


@dataclasses.dataclass(frozen=True)
class MixtureEntry:
    """One dataset of a mixture; ``weight`` is the multiplier, doubled when ``diverse``."""

    name: str
    multiplier: float = 1.0
    diverse: bool = False

    @property
    def weight(self) -> float:
        return self.multiplier * (2.0 if self.diverse else 1.0)


@dataclasses.dataclass(frozen=True)
class Mixture:
    """A named, declarative mixture (see module docstring)."""

    name: str
    datasets: tuple[MixtureEntry, ...]
    balance: bool = True
    rules: tuple[str, ...] = ()
    filters: dict[str, Any] = dataclasses.field(default_factory=dict)
    stream: dict[str, Any] = dataclasses.field(default_factory=dict)
    description: str = ""
    source: str = ""


def named_mixtures() -> list[str]:
    """Names of the built-in mixtures."""
    return sorted(f[: -len(".toml")] for f in os.listdir(NAMED_DIR) if f.endswith(".toml"))


def load_mixture(name_or_path: str) -> Mixture:
    """A built-in mixture by name, or a TOML/YAML mixture file. SpecError names what is wrong."""
    if os.path.exists(name_or_path):
        return _from_file(name_or_path)
    path = os.path.join(NAMED_DIR, f"{name_or_path}.toml")
    if os.path.exists(path):
        return _from_file(path)
    close = difflib.get_close_matches(name_or_path, named_mixtures(), n=3)
    hint = (
        f"; did you mean {', '.join(close)}?"
        if close
        else f"; named mixtures: {', '.join(named_mixtures())}"
    )
    raise SpecError(f"no mixture {name_or_path!r} (neither a file nor a named mixture){hint}")


def _from_file(path: str) -> Mixture:
    return mixture_from_dict(load_table(path, "mixture file", toml_by_default=True), origin=path)


def mixture_from_dict(data: Any, origin: str = "mixture") -> Mixture:
    """A parsed TOML/YAML dict -> a checked Mixture."""
    if not isinstance(data, dict):
        raise SpecError(f"{origin}: the top level must be a table")
    check_keys(data, TOP_KEYS, origin)
    entries = data.get("datasets")
    if not entries:
        raise SpecError(f"{origin}: no [[datasets]]")
    seen: dict[str, MixtureEntry] = {}
    for i, raw in enumerate(entries):
        if isinstance(raw, str):
            raw = {"name": raw}
        if not isinstance(raw, dict) or "name" not in raw:
            raise SpecError(f"{origin}: datasets[{i}] needs a name")
        check_keys(raw, ENTRY_KEYS, f"{origin} datasets[{i}] ({raw.get('name')})")
        multiplier = raw.get("multiplier", 1.0)
        if not isinstance(multiplier, (int, float)) or multiplier < 0:
            raise SpecError(f"{origin}: {raw['name']}: multiplier must be a number >= 0")
        entry = MixtureEntry(str(raw["name"]), float(multiplier), bool(raw.get("diverse", False)))
        seen.setdefault(entry.name, entry)  # a repeated name keeps its first weight (as Octo)
    rules = tuple(data.get("rules", ()))
    for rule in rules:
        if rule not in RULES:
            raise SpecError(f"{origin}: unknown rule {rule!r}; known: {', '.join(RULES)}")
    filters = dict(data.get("filters", {}))
    check_keys(filters, FILTER_KEYS, f"{origin} [filters]")
    _check_qa_filters(filters, origin)
    return Mixture(
        name=str(data.get("name") or os.path.splitext(os.path.basename(origin))[0]),
        datasets=tuple(seen.values()),
        balance=bool(data.get("balance", True)),
        rules=rules,
        filters=filters,
        stream=dict(data.get("stream", {})),
        description=str(data.get("description", "")),
        source=str(data.get("source", "")),
    )


def _check_qa_filters(filters: dict[str, Any], origin: str) -> None:
    """SpecError unless ``exclude_qa`` is a list of known QA flags and ``trim_idle`` a bool."""
    flags = filters.get("exclude_qa", [])
    if not isinstance(flags, list) or not all(isinstance(f, str) for f in flags):
        raise SpecError(f"{origin}: [filters] exclude_qa must be a list of QA flag names")
    unknown = sorted(set(flags) - set(qa.FLAGS))
    if unknown:
        raise SpecError(
            f"{origin}: [filters] exclude_qa: unknown flag(s) {', '.join(unknown)}; "
            f"known: {', '.join(qa.FLAGS)}"
        )
    if not isinstance(filters.get("trim_idle", False), bool):
        raise SpecError(f"{origin}: [filters] trim_idle must be true or false")


def mixture_to_toml(m: Mixture) -> str:
    """Serialize a mixture in the file format ``load_mixture`` reads."""
    lines = [f"name = {json.dumps(m.name)}"]
    if m.description:
        lines.append(f"description = {json.dumps(m.description)}")
    if m.source:
        lines.append(f"source = {json.dumps(m.source)}")
    lines.append(f"balance = {'true' if m.balance else 'false'}")
    lines.append(f"rules = [{', '.join(json.dumps(r) for r in m.rules)}]")
    if m.filters:
        lines += ["", "[filters]"] + [f"{k} = {_toml_value(v)}" for k, v in m.filters.items()]
    if m.stream:
        lines += ["", "[stream]"] + [f"{k} = {_toml_value(v)}" for k, v in m.stream.items()]
    for e in m.datasets:
        lines += [
            "",
            "[[datasets]]",
            f"name = {json.dumps(e.name)}",
            f"multiplier = {e.multiplier!r}",
        ]
        if e.diverse:
            lines.append("diverse = true")
    return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    """A settings value as TOML: tables inline (``{primary = [64, 64]}``), the rest as JSON
    writes it (TOML's strings, numbers, booleans and arrays read the same)."""
    if isinstance(v, dict):
        return (
            "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
        )
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(v)


def named_mixture_texts(reference_path: str) -> dict[str, str]:
    """The files of mixtures/named/, generated from mixtures_reference.json."""
    with open(reference_path) as f:
        ref = json.load(f)
    out = {}
    octo_source = "octo-models/octo octo/data/oxe/oxe_dataset_mixes.py (via shared/data/oxe_catalog/mixtures_reference.json)"
    for name, pairs in ref["octo"].items():
        entries = []
        for ds, w in pairs:
            if ds not in {e.name for e in entries}:
                entries.append(MixtureEntry(ds, float(w)))
        m = Mixture(
            name=name,
            datasets=tuple(entries),
            balance=True,
            rules=("require_images", "require_eef_delta"),
            description=f"Octo's {name!r} mixture; multipliers on natural size (balance_weights=True).",
            source=octo_source,
        )
        out[name] = "# Generated by scripts/build_mixtures.py; do not edit.\n" + mixture_to_toml(m)
    for name, weights in ref.get("remix_learned", {}).items():
        m = Mixture(
            name=f"remix_{name}",
            datasets=tuple(MixtureEntry(ds, float(w)) for ds, w in weights.items()),
            balance=False,
            rules=("require_images", "require_eef_delta"),
            description="Re-Mix's learned weights: final sampling probabilities, not multipliers (balance off).",
            source="jhejna/remix openx/data/mixes.py (via shared/data/oxe_catalog/mixtures_reference.json)",
        )
        out[m.name] = "# Generated by scripts/build_mixtures.py; do not edit.\n" + mixture_to_toml(
            m
        )
    return out
