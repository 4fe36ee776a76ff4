"""`oxe inspect PATH`: table, JSON and plot of a standardized dataset or a data dir."""

import json
import os

from oxe_cli import oxe


def test_inspect_dataset_table_json_and_plot(converted_real_bridge, tmp_path):
    out = oxe("inspect", converted_real_bridge)
    assert out.returncode == 0, out.stderr
    assert "25 episodes, 225 transitions" in out.stdout and "not normalized" in out.stdout
    assert "4 distinct instructions" in out.stdout
    out = oxe("inspect", converted_real_bridge, "--json", "--plot", str(tmp_path / "h.png"))
    doc = json.loads(out.stdout)
    assert doc["statistics"]["num_trajectories"] == 25 and doc["cached"]
    assert (tmp_path / "h.png").read_bytes()[:4] == b"\x89PNG"


def test_inspect_data_dir_finds_every_dataset(converted_real_bridge):
    data_dir = os.path.dirname(os.path.dirname(converted_real_bridge))
    out = oxe("inspect", data_dir, "--json")
    docs = json.loads(out.stdout)
    docs = docs if isinstance(docs, list) else [docs]
    assert [d["path"] for d in docs] == [converted_real_bridge]


def test_inspect_nothing_there(tmp_path):
    out = oxe("inspect", str(tmp_path))
    assert out.returncode == 2 and "no standardized dataset" in out.stderr
