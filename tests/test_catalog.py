"""The project's catalog of the real OXE collection, and its sync with shared/."""

import json
import os

import pytest

from oxe_pipeline.core import paths
from oxe_pipeline.io import catalog


def test_every_number_has_a_source():
    for name in catalog.names():
        entry = catalog.get(name)
        for key in ("episodes", "transitions", "size_gib"):
            value = entry.get(key)
            if value is not None:
                assert value["source"] and value["value"] > 0, (name, key)
    octo = [n for n in catalog.names() if catalog.get(n)["in_octo_mix"]]
    assert all(
        catalog.get(n)["transitions"] for n in octo
    )  # enough to inspect Octo's mixture offline
    assert catalog.get("nyu_door_opening_surprising_effectiveness")["transitions"]["estimated"]


def test_catalog_matches_shared():
    shared = paths.shared_dir()
    ref = os.path.join(shared or "", "data", "oxe_catalog")
    if not os.path.isdir(ref):
        pytest.skip("shared/data/oxe_catalog is not on this machine")
    built = json.loads(json.dumps(catalog.build_catalog(ref), sort_keys=True))
    assert built == catalog.load(), (
        "oxe_pipeline/io/catalog/oxe_catalog.json is stale: run scripts/build_catalog.py"
    )


def test_unknown_name():
    with pytest.raises(KeyError, match="did you mean kuka"):
        catalog.get("kukaa")
