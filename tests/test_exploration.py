"""Exploration schedule and curriculum stages."""
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from torchrl_pp import geometry as geo
from torchrl_pp import keys as K
from torchrl_pp.policy.exploration import PickPlaceExploration, RandomPickPlacePolicy
from torchrl_pp.training.curriculum import Stage, stage_at


class _RecordingPolicy(TensorDictModuleBase):
    """Stand-in for the inference policy: records which selection it was asked for."""

    in_keys = [K.GRASP_IMAGE]
    out_keys = [K.GRASP_POSE]

    def __init__(self):
        super().__init__()
        self.selection, self.calls = "greedy", []

    def forward(self, td):
        self.calls.append(self.selection)
        return td


def _obs(batch=()):
    return TensorDict({K.GRASP_IMAGE: torch.zeros(*batch, 1, 110, 110),
                       K.PLACE_IMAGE: torch.zeros(*batch, 1, 110, 110)}, batch)


def test_random_policy_stays_inside_the_bin_and_uses_given_grasp():
    pol = RandomPickPlacePolicy(seed=1)
    td = pol(_obs((64,)))
    for key in (K.GRASP_POSE, K.PLACE_POSE):
        pose = td[key]
        assert pose.shape == (64, 4)
        assert pose[:, :2].abs().max() <= geo.BIN_HALF_SIZE - pol.margin + 1e-6
        assert pose[:, 3].abs().max() <= math.pi / 2
    assert td[K.GRASP_PRIMITIVE].dtype == torch.int64 and td[K.GRASP_PRIMITIVE].max() < 4
    given = RandomPickPlacePolicy(grasp_from=(("oracle", "grasp_pose"), ("oracle", "grasp_primitive")))
    obs = _obs((3,))
    obs["oracle", "grasp_pose"] = torch.full((3, 4), 0.01)
    obs["oracle", "grasp_primitive"] = torch.full((3,), 2)
    out = given(obs)
    assert torch.equal(out[K.GRASP_POSE], torch.full((3, 4), 0.01))
    assert (out[K.GRASP_PRIMITIVE] == 2).all()


def test_schedule_bootstrap_then_decay_then_greedy():
    model = _RecordingPolicy()
    expl = PickPlaceExploration(model, RandomPickPlacePolicy(), bootstrap_actions=10, eps_start=0.8,
                                eps_end=0.0, eps_decay_actions=100, greedy_after=200, seed=0)
    expl(_obs())
    assert expl.phase == "bootstrap" and model.calls == []
    expl.step(10)
    assert expl.phase == "eps-sample" and float(expl.eps) == pytest.approx(0.8)
    expl.step(50)
    assert float(expl.eps) == pytest.approx(0.4)
    for _ in range(400):
        expl(_obs())
    share_random = model.calls.count("random") / len(model.calls)
    assert 0.3 < share_random < 0.5 and set(model.calls) == {"random", "sample"}
    expl.step(200)
    assert expl.phase == "eps-greedy" and float(expl.eps) == 0.0
    model.calls.clear()
    for _ in range(20):
        expl(_obs())
    assert set(model.calls) == {"greedy"}


def test_schedule_state_round_trips_through_state_dict():
    a = PickPlaceExploration(_RecordingPolicy(), RandomPickPlacePolicy(), bootstrap_actions=5)
    a.step(42)
    b = PickPlaceExploration(_RecordingPolicy(), RandomPickPlacePolicy(), bootstrap_actions=5)
    b.load_state_dict(a.state_dict())
    assert int(b.actions) == 42 and float(b.eps) == pytest.approx(float(a.eps))


def test_stage_at():
    stages = [Stage(10, 1), Stage(30, 3), Stage(0, 6)]
    assert [stage_at(stages, a) for a in (0, 9, 10, 29, 30, 10_000)] == [0, 0, 1, 1, 2, 2]


def test_bootstrap_mixes_given_and_random_grasps():
    pol = RandomPickPlacePolicy(grasp_from=(("oracle", "grasp_pose"), ("oracle", "grasp_primitive")),
                                grasp_from_share=0.5, seed=3)
    obs = _obs((400,))
    obs["oracle", "grasp_pose"] = torch.full((400, 4), 0.5)  # outside any bin: easy to tell apart
    obs["oracle", "grasp_primitive"] = torch.full((400,), 3)
    out = pol(obs)
    given = (out[K.GRASP_POSE] == 0.5).all(-1)
    assert 0.4 < given.float().mean() < 0.6
    assert (out[K.GRASP_PRIMITIVE][given] == 3).all()
    assert out[K.GRASP_POSE][~given][:, :2].abs().max() < geo.BIN_HALF_SIZE
