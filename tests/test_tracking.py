"""A short run writes real wandb offline files (or CSV), pictures and a video, with the expected metrics."""
import subprocess
import sys

import pytest

pytest.importorskip("sapien")

TINY = ["collect.total_actions=16", "collect.actions_per_batch=8", "exploration.bootstrap_actions=8",
        "train.min_transitions=8", "train.updates_per_batch=1", "train.batch_size=8", "policy.rotations=3",
        "policy.proposals=4", "policy.width=0.25", "logger.picture_every=8"]


def _train(run, *extra):
    r = subprocess.run([sys.executable, "-m", "torchrl_pp", "train", "quickstart", *TINY, *extra, "--run-dir", str(run),
                        "--no-eval"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]


def test_wandb_offline_run_files(tmp_path):
    run = tmp_path / "w"
    _train(run)  # the recipe's default: wandb, offline
    assert list(run.glob("wandb/offline-run-*/run-*.wandb")), "no offline wandb run file"
    media = list(run.glob("wandb/offline-run-*/files/media/**/*"))
    assert any(p.suffix == ".png" for p in media) and any(p.suffix == ".mp4" for p in media)
    pics = {p.name.split("-")[0] for p in (run / "pictures").iterdir()}
    assert {"heatmaps", "before_goal_result", "episode"} <= pics
    # the learning curves read both records: a run resumed by a newer version may hold its first
    # part in wandb only; where both hold a step, metrics.jsonl wins
    import json

    from torchrl_pp.record.curves import read_history

    full = read_history(run)["grasp_success"]
    assert [s for s, _ in full] == [8, 16]
    (run / "metrics.jsonl").write_text(json.dumps({"actions": 16, "grasp_success": 0.123}) + "\n")
    assert read_history(run)["grasp_success"] == [full[0], (16, 0.123)]


def test_csv_logger_scalars(tmp_path):
    run = tmp_path / "c"
    _train(run, "logger.backend=csv")
    names = {p.stem for p in run.glob("logs/**/scalars/*.csv")}
    for metric in ("grasp_success", "epsilon", "curriculum_stage", "actions_per_s", "train_samples_per_s",
                   "loss_grasp", "loss_place", "loss_merge", "bce_merge_hindsight", "bce_place_augmented_hindsight", "xi_goal"):
        assert metric in names, (metric, sorted(names))
