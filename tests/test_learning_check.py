"""Learning check on synthetic data (no simulator): after a short training on hindsight and
augmented-hindsight samples, the place reward ranks the executed placement above its jiggled
versions (the paper's claim that the NCE place reward localises the goal, §III-C)."""
from __future__ import annotations

import time

import torch
from tensordict import TensorDict

from torchrl_pp import geometry
from torchrl_pp import keys as K
from torchrl_pp.data.buffer import TrainingSampler
from torchrl_pp.data.samples import jiggle_poses, sample_jiggle
from torchrl_pp.keys import SampleType
from torchrl_pp.nets import NetConfig, PickPlaceNets, make_training_graph
from torchrl_pp.objectives.loss import PickPlaceLoss

from synthetic import make_synthetic_transitions

STEPS, BATCH, JIGGLES = 120, 32, 8


def _windows(data, poses, reps):
    rep = lambda x: x.repeat_interleave(reps, 0)  # noqa: E731
    return TensorDict({
        K.GRASP_WINDOW: geometry.crop_windows(rep(data[K.GRASP_IMAGE]), rep(data[K.GRASP_POSE])),
        K.PLACE_WINDOW: geometry.crop_windows(rep(data[K.PLACE_IMAGE]), poses),
        K.TARGET_WINDOW: geometry.crop_windows(rep(data["next", K.RESULT_IMAGE]), poses),
    }, [poses.shape[0]])


def test_place_reward_ranks_correct_placement_above_jiggles():
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # 2 threads on 2 busy shared cores was 10x slower
    try:
        # boxes of random size at random poses, placed into a bin with clutter; held-out test set
        train = make_synthetic_transitions(200, steps_per_episode=2, clutter=2, seed=1)
        test = make_synthetic_transitions(40, steps_per_episode=2, clutter=2, seed=2)
        nets = PickPlaceNets(NetConfig(width=0.25))  # a quarter of the paper's channels
        graph = make_training_graph(nets)
        loss = PickPlaceLoss(graph)
        # a higher lr than the paper's 2e-4 so that a few hundred steps suffice
        optim = torch.optim.Adam(nets.parameters(), lr=3e-3)
        sampler = TrainingSampler(train, mix={SampleType.HINDSIGHT: 0.5, SampleType.AUGMENTED_HINDSIGHT: 0.5},
                                  batch_size=BATCH, seed=0)
        t0 = time.time()
        for _ in range(STEPS):
            out = loss(sampler.sample())
            total = out["loss_grasp"] + out["loss_place"] + out["loss_merge"]
            optim.zero_grad()
            total.backward()
            optim.step()
        train_s = time.time() - t0

        nets.eval()
        n = test.shape[0]
        pose = test[K.PLACE_POSE]
        jig = sample_jiggle(n * JIGGLES, generator=torch.Generator().manual_seed(5))
        with torch.no_grad():
            correct = graph(_windows(test, pose, 1))
            jiggled = graph(_windows(test, jiggle_poses(pose.repeat_interleave(JIGGLES, 0), jig), JIGGLES))
        report = {}
        for key in (K.MERGE_REWARD, K.PLACE_REWARD):  # xi (final place reward) and xi_p
            c = correct[key].flatten()
            j = jiggled[key].view(n, JIGGLES)
            report[key] = (float((c[:, None] > j).float().mean()), float((c > j.max(1).values).float().mean()))
        print(f"trained {STEPS} steps in {train_s:.1f} s; (pairwise, above-all-jiggles): {report}")
        # most test placements score above every one of their jiggled versions
        assert report[K.MERGE_REWARD][0] > 0.85 and report[K.MERGE_REWARD][1] > 0.6, report
        assert report[K.PLACE_REWARD][0] > 0.85, report
    finally:
        torch.set_num_threads(threads)
