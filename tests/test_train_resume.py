"""A training run killed with SIGKILL resumes from its checkpoint and loses no stored transition."""
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

pytest.importorskip("sapien")

from torchrl_pp.data.buffer import TransitionStore  # noqa: E402
from torchrl_pp.keys import GRASP_IMAGE  # noqa: E402
from torchrl_pp.nets.model_io import load_model  # noqa: E402

TOTAL = 38  # not a multiple of the collector batch (4): the run must still store exactly this many
ARGS = [f"collect.total_actions={TOTAL}", "collect.actions_per_batch=4", "exploration.bootstrap_actions=28",
        "train.min_transitions=8", "train.updates_per_batch=1", "train.batch_size=8", "policy.rotations=3",
        "policy.proposals=4", "policy.width=0.25", "checkpoint.every_actions=8", "logger.backend=csv",
        "logger.picture_every=1000000", "checkpoint.keep_models_at=[8,24,36]"]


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
    # the killed run's checkpoint carries the time it ran, so a resumed run's wall time is the total
    from torchrl.checkpoint import Checkpoint

    from torchrl_pp.training.trainer import RunState

    state = RunState("check")
    Checkpoint(run_state=state).load(ckpts[-1], components={"run_state"})
    assert state.actions >= 16 and state.wall_time > 0
    before = TransitionStore(run / "buffer", capacity=100000)
    n_killed = len(before)
    assert 16 <= n_killed < TOTAL
    kept = before[:n_killed][GRASP_IMAGE].clone()
    del before
    first_milestone = run / "milestones" / "model_000008.pt"
    assert first_milestone.is_file()  # kept before the kill...
    first_bytes = first_milestone.read_bytes()

    proc = _run("resume", str(run), "--no-eval")
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    after = TransitionStore(run / "buffer", capacity=100000)
    assert len(after) == TOTAL  # exactly the recipe's actions: nothing lost, nothing collected twice
    assert torch.equal(after[:n_killed][GRASP_IMAGE], kept)
    info = load_model(run).info
    assert info["actions"] == TOTAL and info["updates"] > 0
    # ...and not written again by the resumed run, which keeps the later milestones at their action counts
    assert first_milestone.read_bytes() == first_bytes
    assert sorted(p.name for p in (run / "milestones").glob("*.pt")) == [
        "model_000008.pt", "model_000024.pt", "model_000036.pt"]
    assert [load_model(run / "milestones" / f"model_{m:06d}.pt").info["actions"] for m in (8, 24, 36)] == [8, 24, 36]
    ckpt = load_model(sorted((run / "checkpoints").glob("checkpoint-*"))[-1])
    assert ckpt.info["weights"] == "learner" and ckpt.info["actions"] == TOTAL
    # the audit reads the run folder with the run's own sampler; the resumed env's transitions
    # do not repeat the killed one's (bin_episode, bin_step) keys
    proc = _run("audit", str(run), "--batches", "1", "--batch-size", "32")
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, out
    import json
    report = json.loads((run / "audit" / "audit.json").read_text())
    assert report["transitions"] == TOTAL and report["unique_keys"] == TOTAL, out
    assert (run / "audit" / "samples.png").is_file()


def test_offline_phase_checkpoints_and_resume_extends_it(tmp_path):
    """After collection, ``train.offline_updates`` gradient steps on the buffer; ``resume`` with a
    larger count continues them without collecting again. With ``checkpoint.offline_select_every``
    the phase scores its own checkpoints on the selection scenes, apart from the collection's."""
    import json

    run = tmp_path / "offline"
    args = [a for a in ARGS if not a.startswith(("collect.total_actions", "exploration.bootstrap_actions"))]
    args += ["collect.total_actions=12", "exploration.bootstrap_actions=12", "train.offline_updates=6",
             "train.offline_checkpoint_every=3", "checkpoint.select_placements=1", "checkpoint.select_after_actions=12",
             "checkpoint.offline_select_every=6"]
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
    # scored at its multiples of 6 and at its end, each once; the collection's scores stay in their own log
    scores = [json.loads(x) for x in (run / "offline_selection.jsonl").read_text().splitlines()]
    assert [x["offline_updates"] for x in scores] == [6, 9]
    assert all("offline_updates" not in json.loads(x) for x in (run / "selection.jsonl").read_text().splitlines())
    finite = [x for x in scores if x["translation_mm"] is not None]
    if finite:  # one placement of a 12-action model may miss its grasp; a score that exists decides
        best = min(finite, key=lambda x: x["translation_mm"])
        assert load_model(run / "best_offline_model.pt").info["offline_updates"] == best["offline_updates"]
    else:
        assert not (run / "best_offline_model.pt").exists()


def test_offline_phase_stops_when_its_run_folder_is_replaced(tmp_path, monkeypatch):
    """A run folder deleted and made again by a new run during the offline phase gets nothing
    more from the old run: it stops with a one-line error at its next checkpoint."""
    import shutil

    from torchrl_pp.config.recipe import load_recipe
    from torchrl_pp.errors import UserError
    import torchrl_pp.training.trainer as trainer

    run = tmp_path / "offline"
    args = [a for a in ARGS if not a.startswith(("collect.total_actions", "exploration.bootstrap_actions"))]
    cfg = load_recipe("quickstart", args + ["collect.total_actions=12", "exploration.bootstrap_actions=12",
                                             "train.offline_updates=6", "train.offline_checkpoint_every=3"])
    step, new_lock = trainer.gradient_step, []

    def step_then_replace(loss_fn, optim, sampler, state, **kw):
        out = step(loss_fn, optim, sampler, state, **kw)
        if state.offline_updates == 1 and not new_lock:  # the second offline step
            shutil.rmtree(run)
            run.mkdir()
            new_lock.append(trainer.lock_run_dir(run))  # a new run of the same name
        return out

    monkeypatch.setattr(trainer, "gradient_step", step_then_replace)
    with pytest.raises(UserError, match="removed or replaced"):
        trainer.train(cfg, run_dir=run, evaluate=False)
    assert new_lock, "the offline phase never ran"
    assert sorted(p.name for p in run.iterdir()) == [".lock"]  # nothing written into the new run
    new_lock[0].close()


def test_best_model_selection_and_weight_average_at_checkpoints(tmp_path):
    """``checkpoint.select_placements`` scores every checkpoint on held-out placements and keeps the best;
    with ``train.ema_decay`` the model written is the weight average, and the learning rate anneals."""
    import json

    run = tmp_path / "select"
    args = [a for a in ARGS if not a.startswith(("collect.total_actions", "exploration.bootstrap_actions"))]
    args += ["collect.total_actions=20", "exploration.bootstrap_actions=8", "checkpoint.select_placements=2",
             "checkpoint.select_after_actions=10",
             "train.ema_decay=0.5", "train.lr_anneal_actions=8", "eval.episodes=1", "eval.baselines=false"]
    proc = _run("train", "quickstart", *args, "--run-dir", str(run))
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out
    evaluated = run / ("best_model.pt" if (run / "best_model.pt").exists() else "model.pt")
    assert f"evaluating {evaluated}" in out  # the final evaluation takes the selected model
    lines = [json.loads(x) for x in (run / "selection.jsonl").read_text().splitlines()]
    assert [x["actions"] for x in lines] == [16, 20]  # every checkpoint from 10 actions on, and the final weights
    assert all(x["n"] <= 2 for x in lines)

    # the model file holds the average of the last checkpoint, not the learner's own weights
    from torchrl.checkpoint import Checkpoint

    last = sorted((run / "checkpoints").glob("checkpoint-*"))[-1]
    average = load_model(last)  # a checkpoint loads with its served weights
    assert average.info["weights"] == "weight average" and average.info["actions"] == 20
    learner = load_model(run).nets
    Checkpoint(nets=learner).load(last, components={"nets"})
    written = load_model(run).nets.state_dict()
    assert all(torch.equal(v, written[k]) for k, v in average.nets.state_dict().items())
    assert not all(torch.equal(v, written[k]) for k, v in learner.state_dict().items())
    lrs = [json.loads(x)["lr"] for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert lrs[0] == pytest.approx(2e-4) and lrs[-1] == pytest.approx(2e-5)


def test_a_run_starts_from_init_model(tmp_path):
    """train.init_model loads a model file's weights; with no gradient step, the run's model is that model."""
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.nets.model_io import save_model

    torch.manual_seed(123)
    start = save_model(tmp_path / "start.pt", PickPlaceNets(NetConfig(width=0.25)), recipe={})
    args = [a for a in ARGS if not a.startswith(("collect.total_actions", "exploration.bootstrap_actions",
                                                 "train.min_transitions"))]
    args += ["collect.total_actions=8", "exploration.bootstrap_actions=4", "train.min_transitions=1000",
             f"train.init_model={start}", "checkpoint.select_placements=1"]
    run = tmp_path / "run"
    proc = _run("train", "quickstart", *args, "--run-dir", str(run), "--no-eval")
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, out
    got, want = load_model(run / "model.pt").nets.state_dict(), load_model(start).nets.state_dict()
    assert got.keys() == want.keys()
    assert all(torch.equal(got[k], want[k]) for k in want)
    # the starting model was a selection candidate before the first action
    import json
    first = json.loads((run / "selection.jsonl").read_text().splitlines()[0])
    assert first["actions"] == 0 and first["best"] == (first["translation_mm"] is not None)
    torch.manual_seed(0)  # the run's seed: without init_model it would hold these weights
    other = PickPlaceNets(NetConfig(width=0.25)).state_dict()
    assert not all(torch.equal(other[k], want[k]) for k in want)


def test_offline_phase_resumed_midway_is_bitwise_the_same_and_offline_seed_draws_it_again(tmp_path):
    """The offline phase is deterministic given the collection: stopped after 2 steps and resumed to
    4, it ends with the weights of 4 steps in one go (every random stream is checkpointed).
    ``train.offline_seed`` restarts its draws: the same seed gives the same weights bitwise,
    another other weights, from copies of one collection."""
    import shutil

    from torchrl_pp.config.recipe import load_recipe
    from torchrl_pp.training.trainer import resume, train

    args = [a for a in ARGS if not a.startswith(("collect.total_actions", "exploration.bootstrap_actions"))]
    collected = tmp_path / "collected"  # a small buffer: copytree writes the memory map's holes out
    train(load_recipe("quickstart", args + ["collect.total_actions=12", "exploration.bootstrap_actions=12",
                                            "collect.buffer_size=16"]),
          run_dir=collected, evaluate=False)
    weights = {}
    for name, seed, steps in [("own", None, [4]), ("midway", None, [2, 4]), ("seed7", 7, [4]), ("seed7_again", 7, [4])]:
        shutil.copytree(collected, tmp_path / name)
        for n in steps:
            extra = [] if seed is None else [f"train.offline_seed={seed}"]
            resume(tmp_path / name, overrides=[f"train.offline_updates={n}", *extra], evaluate=False)
        weights[name] = load_model(tmp_path / name).nets.state_dict()

    def same(a, b):
        return all(torch.equal(weights[a][k], weights[b][k]) for k in weights[a])

    assert same("own", "midway")
    assert same("seed7", "seed7_again")
    assert not same("own", "seed7")

    # a collected run's offline phase can train a wider Merge NN input: the paper's weights load
    # into it (the product half of its first layer starts at zero) and the phase trains that half
    shutil.copytree(collected, tmp_path / "product")
    resume(tmp_path / "product", overrides=["train.offline_updates=2", "policy.merge_input=difference_product"],
           evaluate=False)
    nets = load_model(tmp_path / "product").nets
    first = nets.merge.mlp[0].weight
    e = nets.config.embedding_size
    assert nets.config.merge_input == "difference_product" and first.shape[1] == 2 * e
    assert first[:, e:].abs().max() > 0

    # ... and a Window Match NN, added on resume: it trains (fresh, in its own optimiser group,
    # restored midway) and leaves every other weight bitwise as the phase without it gives
    shutil.copytree(collected, tmp_path / "match")
    for n in (2, 4):
        resume(tmp_path / "match", overrides=[f"train.offline_updates={n}", "policy.window_match=true"], evaluate=False)
    match = load_model(tmp_path / "match").nets
    assert match.match is not None
    got = match.state_dict()
    assert all(torch.equal(got[k], weights["own"][k]) for k in weights["own"])
    from torchrl_pp.nets import PickPlaceNets

    torch.manual_seed(load_recipe("quickstart").run.seed)  # the weights the run started it with
    fresh = PickPlaceNets(match.config).match.state_dict()
    trained = match.match.state_dict()
    assert all(not torch.equal(trained[k], fresh[k]) for k in fresh if k.endswith(".weight"))

    # ... and that Window Match NN alone, trained on from the model file of another run (train.offline_from,
    # train.offline_nets=[match]): the other nets leave bitwise as that file's, BatchNorm statistics included
    shutil.copytree(collected, tmp_path / "match_only")
    resume(tmp_path / "match_only", overrides=["train.offline_updates=3", "policy.window_match=true",
                                               "train.offline_nets=[match]",
                                               f"train.offline_from={tmp_path / 'match' / 'model.pt'}"], evaluate=False)
    only = load_model(tmp_path / "match_only").nets.state_dict()
    assert only.keys() == got.keys()
    assert all(torch.equal(only[k], got[k]) for k in got if not k.startswith("match."))
    assert any(k.startswith("grasp.") and "running_mean" in k for k in got)  # frozen BatchNorm was checked too
    assert all(not torch.equal(only[k], got[k]) for k in got if k.startswith("match.") and k.endswith(".weight"))
