"""The registry: every catalog dataset has a decision; `oxe datasets`; docs/datasets.md."""

import json
import os

import pytest
from oxe_cli import oxe

from oxe_pipeline import convert
from oxe_pipeline.app import datasets_doc
from oxe_pipeline.core import paths
from oxe_pipeline.core.errors import RejectedDatasetError, UnknownDatasetError
from oxe_pipeline.io import catalog
from standardizers import registry
from standardizers.spec import Rejection, Standardizer


def test_every_catalog_dataset_has_a_decision():
    entries = registry.entries()
    assert len(catalog.names()) == 70
    for name in catalog.names():
        entry = entries.get(name)
        assert isinstance(entry, Standardizer | Rejection), name
        if isinstance(entry, Rejection):
            assert len(entry.reason) > 30 and entry.category in {
                "no_images",
                "not_eef",
                "broken",
                "unusable",
            }
        else:
            assert entry.sources, name


def test_all_25_octo_datasets_are_standardized_as_eef():
    octo = [n for n in catalog.names() if catalog.get(n)["in_octo_mix"]]
    assert len(octo) == 25
    for name in octo:
        assert registry.get(name).action.encoding == "eef_delta"


def test_oxe_datasets_json_covers_all():
    out = oxe("datasets", "--json", check=True)
    rows = json.loads(out.stdout)
    assert {r["name"] for r in rows} == set(catalog.names())
    assert all(r["decision"] != "undecided" for r in rows)
    by_name = {r["name"]: r for r in rows}
    assert by_name["taco_play"]["gripper_rules"] == ["clip"]
    assert by_name["taco_play"]["cameras"] == {
        "primary": "observation/rgb_static",
        "wrist": "observation/rgb_gripper",
    }
    assert by_name["robot_vqa"]["decision"].startswith("rejected")


def test_docs_datasets_md_is_current():
    with open(os.path.join(paths.REPO_ROOT, "docs", "datasets.md")) as f:
        committed = f.read()
    assert committed == datasets_doc.markdown(datasets_doc.dataset_rows()), (
        "docs/datasets.md is stale: run `make docs`"
    )


def test_rejected_dataset_fails_with_its_reason(tmp_path):
    with pytest.raises(RejectedDatasetError, match="navigation"):
        registry.get("berkeley_gnm_recon")
    out = oxe("convert", "tidybot", "--src", str(tmp_path), "--out", str(tmp_path))
    assert out.returncode == 2 and "rejected" in out.stderr and "text commands" in out.stderr


def test_unknown_name_suggests():
    with pytest.raises(UnknownDatasetError, match="did you mean taco_play"):
        registry.get("taco_plya")


def test_rejected_datasets_are_never_silently_converted(tmp_path):
    with pytest.raises(RejectedDatasetError):
        convert.convert(registry.get("uiuc_d3field"), str(tmp_path), str(tmp_path))


def test_declared_depth_streams_exist_in_the_real_specs():
    for name, std in registry.entries().items():
        if not isinstance(std, Standardizer) or not std.depth:
            continue
        features = catalog.get(name)["features"]
        for role, key in std.depth.items():
            assert f"steps/{key}" in features, (name, role, key)
