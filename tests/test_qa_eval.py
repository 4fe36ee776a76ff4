"""The evaluation of `oxe qa` (benchmarks/qa_eval.py) at a small size: planted defects at three
levels in two schemas (fractal20220817_data; taco_play, with a wrist camera) and clean data,
checked by ``qa.run_qa``. What users may rely on: precision >= 0.95 at every level, recall
>= 0.9 at the easy and middle levels (the hard one may fall), no flag on clean data beyond 5%,
and no flag on every episode of a dataset (language_table declares no gripper)."""

from __future__ import annotations

import pytest

from benchmarks import qa_eval
from oxe_pipeline.stats import qa, qa_episode
from oxe_pipeline.synth import defects

SCHEMAS = ("fractal20220817_data", "taco_play")


@pytest.fixture(scope="module")
def evaluation(tmp_path_factory):
    base = str(tmp_path_factory.mktemp("qa_eval"))
    return qa_eval.run(base, SCHEMAS, episodes=18, side=64, seed=0)


def test_precision_at_every_level_and_recall_at_the_easy_and_middle_ones(evaluation):
    result, cases, _ = evaluation
    details = qa_eval.details(cases)
    for flag in qa.FLAGS:
        for level in defects.LEVELS:
            want, have, hit, right = result["per"].get((flag, level), [0, 0, 0, 0])
            if have:
                assert right / have >= 0.95, (flag, level, details)
            if want and level != "hard":
                assert hit / want >= 0.9, (flag, level, details)
    planted = {f for (f, level), row in result["per"].items() if row[0] and level == "easy"}
    assert planted == set(qa.FLAGS) - {"near_duplicate"}  # easy copies are exact duplicates
    assert result["per"][("near_duplicate", "middle")][0] > 0
    assert sum(c.near_added for c in cases) == 0  # qa.run_qa's grouping found every one


def test_clean_data_and_declared_design(evaluation):
    result, cases, _ = evaluation
    for flag, (have, total) in result["clean"].items():
        assert total and have <= 0.05 * total, (flag, have, total)
    assert result["everywhere"] == []
    declared = [c for c in cases if c.schema == qa_eval.DECLARED]
    assert declared and not any("static_gripper" in v for c in declared for v in c.flags.values())


def test_dataset_findings_at_the_easy_and_middle_levels(evaluation):
    result, _, _ = evaluation
    for flag in qa_episode.DATASET_FLAGS:
        for level in ("easy", "middle"):
            planted, found, false = result["dataset"][(flag, level)]
            assert planted and found == planted and false == 0, (flag, level)
        assert result["dataset"][(flag, "clean")][2] == 0


def test_the_table_names_every_flag_and_level(evaluation):
    result, cases, seconds = evaluation
    text = qa_eval.table(result, cases, seconds)
    for flag in (*qa.FLAGS, *qa_episode.DATASET_FLAGS):
        assert f"| {flag} |" in text
    assert text.count("| hard |") >= len(qa.FLAGS)
