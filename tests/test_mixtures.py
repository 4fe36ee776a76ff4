"""Named and user mixtures, and their resolution against the catalog or a data dir."""

import json
import os

import pytest
from oxe_cli import oxe

from mixtures import load_mixture, named_mixtures
from mixtures.mixture import named_mixture_texts
from mixtures.resolve import resolve
from oxe_pipeline.core import paths
from oxe_pipeline.core.errors import SpecError

# The Octo report's Table "Octo Pretraining Dataset Mixture" (octo-paper.tex), in percent.
OCTO_TABLE = {
    "fractal20220817_data": 17.0,
    "kuka": 17.0,
    "bridge_dataset": 17.0,
    "bc_z": 9.1,
    "stanford_hydra_dataset_converted_externally_to_rlds": 6.0,
    "language_table": 5.9,
    "taco_play": 3.6,
    "furniture_bench_dataset_converted_externally_to_rlds": 3.3,
    "utaustin_mutex": 3.0,
    "austin_sailor_dataset_converted_externally_to_rlds": 2.9,
    "roboturk": 2.8,
    "toto": 2.4,
    "austin_sirius_dataset_converted_externally_to_rlds": 2.3,
    "berkeley_autolab_ur5": 1.5,
    "iamlab_cmu_pickup_insert_converted_externally_to_rlds": 1.2,
    "viola": 1.2,
    "berkeley_fanuc_manipulation": 1.0,
    "nyu_franka_play_dataset_converted_externally_to_rlds": 0.9,
    "ucsd_kitchen_dataset_converted_externally_to_rlds": 0.05,
    "jaco_play": 0.6,
    "berkeley_cable_routing": 0.3,
    "austin_buds_dataset_converted_externally_to_rlds": 0.3,
    "cmu_stretch": 0.2,
    "nyu_door_opening_surprising_effectiveness": 0.1,
    "dlr_edan_shared_control_converted_externally_to_rlds": 0.1,
}


def test_magic_soup_from_the_catalog_matches_the_report():
    out = oxe("inspect", "--mixture", "oxe_magic_soup", "--json", check=True)
    doc = json.loads(out.stdout)
    assert doc["mixture"] == "oxe_magic_soup" and len(doc["datasets"]) == 25 and not doc["excluded"]
    shares = {d["name"]: d["share"] * 100 for d in doc["datasets"]}
    assert sum(shares.values()) == pytest.approx(100)
    for name in ("fractal20220817_data", "kuka", "bridge_dataset"):
        assert shares[name] == pytest.approx(17.0, abs=1.0)
    for name, want in OCTO_TABLE.items():
        # the catalog's counts are not Octo's exact ones: within 1 point, or 30% for small ones
        assert abs(shares[name] - want) <= max(1.0, 0.3 * want), name
    for d in doc["datasets"]:
        assert (
            d["source"].startswith("catalog: ")
            and {"multiplier", "transitions", "has_wrist", "has_language"} <= d.keys()
        )
    assert 0.2 < doc["wrist_share"] < 0.4 and 0.5 < doc["language_share"] < 0.7


def test_plot_writes_a_pie(tmp_path):
    png = tmp_path / "pie.png"
    oxe("inspect", "--mixture", "rtx", "--plot", str(png), check=True)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_named_mixtures_match_the_reference():
    shared = paths.shared_dir()
    ref = os.path.join(shared or "", "data", "oxe_catalog", "mixtures_reference.json")
    if not os.path.exists(ref):
        pytest.skip("shared/data/oxe_catalog/mixtures_reference.json is not on this machine")
    for name, text in named_mixture_texts(ref).items():
        with open(
            os.path.join(
                os.path.dirname(load_mixture.__code__.co_filename), "named", f"{name}.toml"
            )
        ) as f:
            assert f.read() == text, (
                f"mixtures/named/{name}.toml is stale: run scripts/build_mixtures.py"
            )


def test_named_and_balance():
    assert {"bridge", "rtx", "oxe_magic_soup", "oxe_franka"} <= set(named_mixtures())
    m = load_mixture("rtx")
    assert m.balance and dict((e.name, e.multiplier) for e in m.datasets)["taco_play"] == 2.0


def test_user_mixture_rules_filters_and_diverse(tmp_path):
    path = tmp_path / "mix.toml"
    path.write_text(
        """
name = "mine"
rules = ["require_eef_delta"]
[filters]
has_language = true
[[datasets]]
name = "bridge_dataset"
diverse = true
[[datasets]]
name = "kuka"
[[datasets]]
name = "robo_set"
[[datasets]]
name = "tidybot"
[[datasets]]
name = "taco_play"
"""
    )
    res = resolve(load_mixture(str(path)))
    kept = {d.name: d for d in res.datasets}
    assert set(kept) == {"bridge_dataset", "taco_play"}
    assert kept["bridge_dataset"].multiplier == 2.0
    reasons = dict(res.excluded)
    assert (
        "require_eef_delta" in reasons["robo_set"]
        and "rejected" in reasons["tidybot"]
        and "has_language" in reasons["kuka"]
    )
    n_b, n_t = kept["bridge_dataset"].transitions, kept["taco_play"].transitions
    assert kept["bridge_dataset"].share == pytest.approx(2 * n_b / (2 * n_b + n_t))


def test_mixture_errors(tmp_path):
    with pytest.raises(SpecError, match="did you mean oxe_magic_soup"):
        load_mixture("oxe_magic_sop")
    bad = tmp_path / "bad.toml"
    bad.write_text('[[datasets]]\nname = "kuka"\nmultiplyer = 2\n')
    with pytest.raises(SpecError, match="did you mean 'multiplier'"):
        load_mixture(str(bad))


def test_data_dir_sizes_win_over_the_catalog(converted_real_bridge):
    data_dir = os.path.dirname(os.path.dirname(converted_real_bridge))
    res = resolve(load_mixture("bridge"), data_dir)
    d = res.datasets[0]
    assert d.source.startswith("data: ") and d.transitions == 225 and d.share == 1.0


def test_a_mixture_file_round_trips_with_tables_filters_and_qa_filters(tmp_path):
    from mixtures.mixture import mixture_from_dict, mixture_to_toml

    data = {
        "name": "round trip",
        "balance": False,
        "rules": ["require_eef_delta"],
        "filters": {"has_language": True, "exclude_qa": ["duplicate", "idle"], "trim_idle": True},
        "stream": {"window": 3, "image_sizes": {"primary": [64, 64], "wrist": "off"}},
        "datasets": [{"name": "bridge_dataset", "multiplier": 0.25, "diverse": True}],
    }
    m = mixture_from_dict(data)
    path = tmp_path / "m.toml"
    path.write_text(mixture_to_toml(m))
    assert load_mixture(str(path)) == m


def test_unknown_qa_flags_are_named(tmp_path):
    from mixtures.mixture import mixture_from_dict

    with pytest.raises(SpecError, match="unknown flag.*dupe.*known: .*duplicate"):
        mixture_from_dict(
            {"name": "x", "filters": {"exclude_qa": ["dupe"]}, "datasets": ["bridge_dataset"]}
        )
