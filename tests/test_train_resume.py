"""A training run killed with SIGKILL resumes from its checkpoint and loses no stored transition."""
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

pytest.importorskip("sapien")

from torchrl_pp.buffer import TransitionStore  # noqa: E402
from torchrl_pp.keys import GRASP_IMAGE  # noqa: E402
from torchrl_pp.model_io import load_model  # noqa: E402

TOTAL = 36
ARGS = [f"collect.total_actions={TOTAL}", "collect.actions_per_batch=4", "exploration.bootstrap_actions=28",
        "train.min_transitions=8", "train.updates_per_batch=1", "train.batch_size=8", "policy.rotations=3",
        "policy.proposals=4", "policy.width=0.25", "checkpoint.every_actions=8", "logger.backend=csv",
        "logger.picture_every=1000000"]


def _run(*args, **kw):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "torchrl_pp", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env, **kw)


def test_sigkill_then_resume(tmp_path):
    run = tmp_path / "run"
    proc = _run("train", "quickstart", *ARGS, "--run-dir", str(run), "--no-eval")
    deadline = time.time() + 240
    # wait for a scheduled checkpoint and some transitions after it, then kill without warning
    while time.time() < deadline:
        ckpts = sorted((run / "checkpoints").glob("checkpoint-*")) if (run / "checkpoints").exists() else []
        if ckpts and int(ckpts[-1].name.split("-")[-1]) >= 16:
            break
        assert proc.poll() is None, proc.stdout.read()
        time.sleep(0.2)
    else:
        proc.kill()
        pytest.fail("no checkpoint within the time limit")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    before = TransitionStore(run / "buffer", capacity=100000)
    n_killed = len(before)
    assert 16 <= n_killed < TOTAL
    kept = before[:n_killed][GRASP_IMAGE].clone()
    del before

    proc = _run("resume", str(run), "--no-eval")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    after = TransitionStore(run / "buffer", capacity=100000)
    assert len(after) == TOTAL  # exactly the recipe's actions: nothing lost, nothing collected twice
    assert torch.equal(after[:n_killed][GRASP_IMAGE], kept)
    info = load_model(run).info
    assert info["actions"] == TOTAL and info["updates"] > 0


def test_offline_phase_checkpoints_and_resume_extends_it(tmp_path):
    """After collection, ``train.offline_updates`` gradient steps on the buffer; ``resume`` with a
    larger count continues them without collecting again."""
    import json

    run = tmp_path / "offline"
    args = [a for a in ARGS if not a.startswith(("collect.total_actions", "exploration.bootstrap_actions"))]
    args += ["collect.total_actions=12", "exploration.bootstrap_actions=12", "train.offline_updates=6",
             "train.offline_checkpoint_every=3"]
    out, _ = _run("train", "quickstart", *args, "--run-dir", str(run), "--no-eval").communicate(timeout=300)
    first = load_model(run).info
    assert first["offline_updates"] == 6, out
    lines = [json.loads(x) for x in (run / "offline_metrics.jsonl").read_text().splitlines()]
    assert [x["offline_updates"] for x in lines] == [3, 6]
    assert all(x["loss_merge"] > 0 and x["loss_place"] > 0 for x in lines)

    proc = _run("resume", str(run), "train.offline_updates=9", "--no-eval")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    info = load_model(run).info
    assert info["offline_updates"] == 9 and info["updates"] == first["updates"] + 3
    assert info["actions"] == 12 and len(TransitionStore(run / "buffer", capacity=100000)) == 12


def test_best_model_selection_at_checkpoints(tmp_path):
    """``checkpoint.select_placements`` scores every checkpoint on held-out placements and keeps the best."""
    import json

    run = tmp_path / "select"
    args = [a for a in ARGS if not a.startswith(("collect.total_actions", "exploration.bootstrap_actions"))]
    args += ["collect.total_actions=16", "exploration.bootstrap_actions=8", "checkpoint.select_placements=2"]
    proc = _run("train", "quickstart", *args, "--run-dir", str(run), "--no-eval")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    lines = [json.loads(x) for x in (run / "selection.jsonl").read_text().splitlines()]
    assert [x["actions"] for x in lines] == [8, 16]
    assert all(x["n"] <= 2 for x in lines)
