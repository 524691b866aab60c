"""The learning-rate annealing and the weight average of the trainer (no simulator)."""
import pytest
import torch

from torchrl_pp.config.recipe import load_recipe
from torchrl_pp.errors import UserError
from torchrl_pp.nets.weight_average import WeightAverage, make_weight_average
from torchrl_pp.training.trainer import final_model_path, learning_rate_at


def test_learning_rate_is_constant_without_annealing():
    cfg = load_recipe("quickstart", ["train.lr=3e-4", "collect.total_actions=100"])
    assert {learning_rate_at(cfg, a) for a in (0, 50, 100, 1000)} == {3e-4}


def test_learning_rate_anneals_over_the_last_actions_only():
    cfg = load_recipe("quickstart", ["train.lr=1e-3", "collect.total_actions=1000", "train.lr_anneal_actions=400",
                                     "train.lr_final_factor=0.2"])
    assert learning_rate_at(cfg, 0) == learning_rate_at(cfg, 600) == pytest.approx(1e-3)
    assert learning_rate_at(cfg, 800) == pytest.approx(1e-3 * (0.2 + 0.8 * 0.5))  # cosine midpoint
    assert learning_rate_at(cfg, 1000) == learning_rate_at(cfg, 5000) == pytest.approx(2e-4)
    lrs = [learning_rate_at(cfg, a) for a in range(600, 1001, 50)]
    assert all(a > b for a, b in zip(lrs, lrs[1:]))


def test_extending_a_run_moves_the_annealing_to_its_new_end():
    short = load_recipe("quickstart", ["collect.total_actions=1000", "train.lr_anneal_actions=200"])
    longer = load_recipe("quickstart", ["collect.total_actions=2000", "train.lr_anneal_actions=200"])
    assert learning_rate_at(short, 1000) < short.train.lr
    assert learning_rate_at(longer, 1000) == longer.train.lr


def _net():
    torch.manual_seed(0)
    return torch.nn.Sequential(torch.nn.Conv2d(1, 2, 3), torch.nn.BatchNorm2d(2))


def test_weight_average_follows_weights_and_batchnorm_statistics():
    net = _net()
    avg = WeightAverage(net, decay=0.75)
    avg.update()  # the first update copies
    assert torch.equal(avg.module[0].weight, net[0].weight)
    old_w = net[0].weight.detach().clone()
    old_mean = net[1].running_mean.clone()
    with torch.no_grad():
        net[0].weight.add_(1.0)
    net.train()
    net(torch.randn(4, 1, 6, 6))  # moves the BatchNorm statistics
    avg.update()
    torch.testing.assert_close(avg.module[0].weight, 0.75 * old_w + 0.25 * net[0].weight)
    torch.testing.assert_close(avg.module[1].running_mean, 0.75 * old_mean + 0.25 * net[1].running_mean)
    assert not any(p is q for p, q in zip(avg.module.parameters(), net.parameters()))


def test_weight_average_survives_a_torchrl_checkpoint(tmp_path):
    from torchrl.checkpoint import Checkpoint

    net = _net()
    avg = WeightAverage(net, decay=0.9)
    for _ in range(3):
        with torch.no_grad():
            net[0].weight.mul_(1.5)
        avg.update()
    Checkpoint(ema=avg).save(tmp_path / "ck")
    other = WeightAverage(_net(), decay=0.9)
    assert not torch.equal(other.module[0].weight, avg.module[0].weight)
    Checkpoint(ema=other).load(tmp_path / "ck")
    assert torch.equal(other.module[0].weight, avg.module[0].weight)
    assert other.updates == 3


@pytest.mark.parametrize("decay", [1.0, -0.1, 2.0])
def test_bad_ema_decay_is_a_user_error(decay):
    with pytest.raises(UserError, match="ema_decay"):
        make_weight_average(_net(), decay=decay)


def test_ema_decay_zero_means_no_average():
    assert make_weight_average(_net(), decay=0.0) is None


def test_final_evaluation_takes_the_selected_model(tmp_path):
    on = load_recipe("quickstart", ["checkpoint.select_placements=9"])
    off = load_recipe("quickstart")
    assert final_model_path(on, tmp_path) == tmp_path / "model.pt"  # nothing selected yet
    (tmp_path / "best_model.pt").write_bytes(b"")
    assert final_model_path(on, tmp_path) == tmp_path / "best_model.pt"
    assert final_model_path(off, tmp_path) == tmp_path / "model.pt"  # a stale file of an earlier setting


def test_a_short_disk_is_said_in_one_line_before_it_stops_the_run(tmp_path, monkeypatch):
    import shutil
    from collections import namedtuple

    from torchrl_pp.data.buffer import TransitionStore
    from torchrl_pp.training.trainer import warn_if_disk_short
    from synthetic import make_synthetic_transitions

    store = TransitionStore(tmp_path / "buffer", capacity=100)
    store.extend(make_synthetic_transitions(4, seed=0))
    need = store.bytes_to_hold(100)
    assert need > 0 and store.bytes_to_hold(4) == 0
    said = []
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10 * need, 9 * need, need // 2))
    assert warn_if_disk_short(store, total_actions=100, say=said.append)
    assert len(said) == 1 and "collect.total_actions=100" in said[0] and "Fix:" in said[0]
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(10 * need, 8 * need, 2 * need))
    assert not warn_if_disk_short(store, total_actions=100, say=said.append) and len(said) == 1


def test_milestone_models_are_kept_once_at_the_batch_that_reaches_them(tmp_path):
    from torchrl_pp.nets import NetConfig, PickPlaceNets
    from torchrl_pp.nets.model_io import load_model
    from torchrl_pp.training.trainer import RunState, keep_milestone_models

    cfg = load_recipe("quickstart", ["checkpoint.keep_models_at=[100,50]"])  # batches of 25 actions
    nets, state = PickPlaceNets(NetConfig(width=0.25)), RunState("t")
    state.actions = 40
    assert keep_milestone_models(tmp_path, nets, cfg, state) == []
    state.actions = 60
    assert [p.name for p in keep_milestone_models(tmp_path, nets, cfg, state)] == ["model_000050.pt"]
    assert load_model(tmp_path / "milestones" / "model_000050.pt").info["actions"] == 60
    state.actions = 70
    assert keep_milestone_models(tmp_path, nets, cfg, state) == []  # written once
    state.actions = 130  # more than a batch past 100 (a milestone added on resume): these nets are not its model
    assert keep_milestone_models(tmp_path, nets, cfg, state) == []
    assert sorted(p.name for p in (tmp_path / "milestones").iterdir()) == ["model_000050.pt"]
