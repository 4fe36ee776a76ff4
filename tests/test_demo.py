"""A shortened `oxe demo` end to end (few episodes, a dummy model, few steps), so CI keeps the
main job working. The full demo (`make demo`) trains octo-micro for the steps its configuration
fixes; the clock only decides whether it warns before training."""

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
        "--curation-steps",
        "4",
        "--learn-model",
        "dummy",
        "--learn-steps",
        "3,2",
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
    kinds = ("balanced", "curated", "learned", "unaligned")
    assert runs == [f"{k}_seed{s}" for k in kinds for s in (3, 5)]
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
    c = results["choice"]
    assert {k: c[k] for k in ("model", "image_size", "wrist_size", "batch_size", "steps")} == {
        "model": "dummy",
        "image_size": [32, 32],
        "wrist_size": [16, 16],
        "batch_size": 4,
        "steps": 3,
    }
    assert c["runs"] == 8 and c["curation_steps"] == 4 and results["seeds"] == [3, 5]
    steps = {
        r: json.loads((out / "runs" / r / "run.json").read_text())["train"]["steps"] for r in runs
    }
    assert steps == {r: 4 if r.startswith(("balanced", "learned")) else 3 for r in runs}
    learn = results["learned"]["config"]
    assert (learn["model"], learn["reference_steps"], learn["proxy_steps"]) == ("dummy", 3, 2)
    s = results["summary"]
    # the numbers in the report are the run's own
    assert f"{s['mean_action']['action_mse']['mean']:.3f}" in report
    assert (
        f"| yaw | {s['curated']['per_dim']['yaw']:.3f} | {s['unaligned']['per_dim']['yaw']:.3f}"
        in report
    )
    for kind in kinds:
        assert len(s[kind]["action_mse"]["values"]) == 2, kind
    for name in ("bridge_dataset", "fractal20220817_data", "taco_play"):
        assert os.path.exists(out / "std" / name) and os.path.exists(out / "std_unaligned" / name)
        assert name in s["curated"]["datasets"] and name in s["learned"]["datasets"]
    # the bad dataset: in the mixture, checked by oxe qa, weighted by oxe mix learn, not evaluated
    # nor in the gripper-alignment ablation, which trains on the good datasets alone
    assert "jaco_play" not in s["curated"]["datasets"]
    assert not os.path.exists(out / "std_unaligned" / "jaco_play")
    good = json.loads((out / "manifest_curated.json").read_text())["datasets"]
    assert "jaco_play" not in {d["name"] for d in good}
    assert set(s["verdicts"]) == {
        "trained_beats_mean_action",
        "aligned_beats_unaligned_on_gripper",
        "learned_beats_balanced",
    }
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


def test_a_fast_and_a_slow_machine_plan_the_same_steps(tmp_path, monkeypatch, capsys):
    """The probe's speed only decides the estimate and the warning, never the steps."""
    from oxe_pipeline.app import demo_train
    from oxe_pipeline.app.demo_state import DEMO_MODEL, DEMO_STEPS, DemoRun

    plans = {}
    for label, per_step in (("fast", 0.001), ("slow", 5.0)):
        monkeypatch.setattr(demo_train, "time_a_step", lambda *a, per_step=per_step, **k: per_step)
        run = DemoRun(
            str(tmp_path),
            15.0,
            DEMO_MODEL,
            DEMO_STEPS,
            1500,
            40,
            12,
            (0, 1),
            64,
            16,
            "dummy",
            (8, 8),
        )
        run.runs = demo_train.planned_runs(run.seeds)
        run.manifests["curated"] = "unused: the probe is replaced"
        plans[label] = (demo_train._plan(run, {}), run.results["choice"], capsys.readouterr().out)
    (fast, fast_choice, fast_out), (slow, slow_choice, slow_out) = plans["fast"], plans["slow"]
    assert fast == slow == DEMO_MODEL
    fixed = ("model", "steps", "curation_steps", "runs", "batch_size", "learning_rate")
    assert {k: fast_choice[k] for k in fixed} == {k: slow_choice[k] for k in fixed}
    assert slow_choice["estimated_minutes"] > 15 > fast_choice["estimated_minutes"]
    assert "warning" in slow_out and "past the 15-minute limit" in slow_out
    assert "warning" not in fast_out


def test_gap_is_better_only_beyond_the_larger_spread():
    from oxe_pipeline.app.demo_train import gap

    g = gap([0.30, 0.34], [0.60, 0.50])  # gap 0.23, spreads 0.04 and 0.10
    assert g["better"] and g["apart"] and g["spread"] == pytest.approx(0.10)
    assert g["gap"] == pytest.approx(0.23)
    close = gap([0.30, 0.34], [0.40])  # gap 0.08 against the better side's spread 0.04
    assert close["better"]
    wide = gap([0.10, 0.50], [0.40])  # gap 0.10 against a spread of 0.40
    assert not wide["better"] and not wide["apart"]


def _run(mse: float, grip: float) -> dict:
    dims = {d: mse for d in ("x", "y", "z", "roll", "pitch", "yaw")}
    per = {"action_mse": mse, "gripper_accuracy": grip}
    return {**per, "per_dim": dims, "datasets": {"a": dict(per), "b": dict(per)}}


def test_four_seeds_are_judged_in_pairs_and_the_report_counts_them():
    from oxe_pipeline.app.demo_pairs import pairs_table
    from oxe_pipeline.app.demo_train import summarize

    scores = {
        "curated": [_run(0.20, 0.97), _run(0.22, 0.96), _run(0.21, 0.97), _run(0.90, 0.97)],
        "unaligned": [_run(0.21, 0.80) for _ in range(4)],
        "balanced": [_run(0.60, 0.90) for _ in range(4)],
        "learned": [_run(0.30, 0.95), _run(0.31, 0.95), _run(0.70, 0.95), _run(0.30, 0.95)],
    }
    baseline = _run(0.70, 0.55)
    s = summarize(scores, baseline)
    first, second = s["pairs"]
    assert first["runs"] == [0, 1] and all(first["verdicts"].values())
    # the second pair: one curated seed worse than the mean action, one learned seed worse
    assert not second["verdicts"]["trained_beats_mean_action"]
    assert second["verdicts"]["aligned_beats_unaligned_on_gripper"]
    assert not second["verdicts"]["learned_beats_balanced"]
    table = "\n".join(pairs_table(s["pairs"], [0, 1, 2, 3]))
    assert "| 0, 1 |" in table and "| 2, 3 |" in table
    assert "trained beats mean action 1 of 2" in table
    assert "aligned beats unaligned on gripper 2 of 2" in table
