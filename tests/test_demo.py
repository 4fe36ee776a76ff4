"""A shortened `oxe demo` end to end (few episodes, a dummy model, few steps), so CI keeps the
main job working. The full demo (`make demo`) picks octo-tiny or octo-mini to fit its
15-minute budget."""

import json
import os

import pytest
from oxe_cli import oxe


def test_short_demo_end_to_end(tmp_path):
    out = tmp_path / "demo"
    proc = oxe(
        "demo",
        "--out",
        str(out),
        "--model",
        "dummy",
        "--steps",
        "3",
        "--episodes",
        "3",
        "--eval-episodes",
        "2",
        "--batch-size",
        "4",
        "--image-size",
        "32",
        "--seeds",
        "3,5",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    runs = sorted(os.listdir(out / "runs"))
    assert runs == ["curated_seed3", "curated_seed5", "learned_seed3", "learned_seed5"] + [
        "unaligned_seed3"
    ]
    report = (out / "report.md").read_text()
    results = json.loads((out / "results.json").read_text())
    for plot in (
        "mixture_shares.png",
        "actions_before_after.png",
        "samples.png",
        "loss_curves.png",
        "evaluation.png",
        "qa_summary.png",
        "learned_weights.png",
    ):
        assert (out / "plots" / plot).read_bytes()[:4] == b"\x89PNG", plot
        assert f"plots/{plot}" in report
    assert {k: v for k, v in results["choice"].items() if k != "why"} == {
        "model": "dummy",
        "image_size": [32, 32],
        "wrist_size": [16, 16],
        "batch_size": 4,
        "steps": 3,
        "runs": 5,
    }
    s = results["summary"]
    # the numbers in the report are the run's own
    assert f"{s['mean_action']['action_mse']['mean']:.3f}" in report
    assert (
        f"| yaw | {s['learned']['per_dim']['yaw']:.3f} | {s['curated']['per_dim']['yaw']:.3f}"
        in report
    )
    assert (
        len(s["curated"]["action_mse"]["values"]) == 2
        and len(s["unaligned"]["gripper_accuracy"]["values"]) == 1
    )
    for name in ("bridge_dataset", "fractal20220817_data", "taco_play"):
        assert os.path.exists(out / "std" / name) and os.path.exists(out / "std_unaligned" / name)
        assert name in s["curated"]["datasets"] and name in s["learned"]["datasets"]
    # the bad dataset: in the mixture, checked by oxe qa, weighted by oxe mix learn, not evaluated
    assert "jaco_play" not in s["curated"]["datasets"]
    assert results["qa"]["bad_dataset"] == "jaco_play"
    assert {d["name"] for d in results["learned"]["datasets"]} >= {"jaco_play", "taco_play"}
    assert len(s["learned"]["action_mse"]["values"]) == 2
    v = s["learned_verdict"]
    assert "## Curation that learns" in report and f"{v['mean_error']['gap']:+.3f}" in report
    good = 1 - results["learned"]["weights"]["jaco_play"]  # the learned runs' good samples
    assert f"{good:.0%} learned + QA" in report
    assert (out / "learned_mixture.toml").exists() and (out / "learned_mixture.json").exists()


@pytest.mark.parametrize("seeds", ["1", "0,0", "0,x"])
def test_the_demo_refuses_seeds_it_cannot_judge_a_spread_by(seeds, tmp_path):
    proc = oxe("demo", "--out", str(tmp_path), "--seeds", seeds)
    assert proc.returncode == 2 and "--seeds" in proc.stderr and repr(seeds) in proc.stderr


def _scores(mean: float, worst: float) -> dict:
    return {"action_mse": mean, "datasets": {"a": {"action_mse": worst}, "b": {"action_mse": mean}}}


def test_learned_verdict_tells_a_gap_beyond_the_spread_from_ranges_apart():
    from oxe_pipeline.app.demo_train import learned_verdict

    balanced = [_scores(0.60, 0.70), _scores(0.50, 0.60)]  # spread 0.10 in both
    clear = learned_verdict([_scores(0.35, 0.45), _scores(0.36, 0.46)], balanced)
    assert clear["better"] and clear["apart"]
    close = learned_verdict([_scores(0.45, 0.55), _scores(0.47, 0.57)], balanced)  # gap 0.09
    assert close["apart"] and not close["better"]
    assert close["mean_error"]["gap"] == pytest.approx(0.09)
    mixed = learned_verdict([_scores(0.40, 0.50), _scores(0.55, 0.65)], balanced)
    assert not mixed["apart"] and not mixed["better"]
