"""Training throughput: samples/s at batch 64 on 32x32 windows, with and without the data pipeline.

The pipeline is what the trainer runs: :class:`torchrl_pp.data.buffer.TrainingSampler` drawing a
batch of the paper's sample types (default mix) from a memory-mapped
:class:`torchrl_pp.data.buffer.TransitionStore` (index refresh, memmap gathers, window crops),
then :class:`torchrl_pp.objectives.loss.PickPlaceLoss` forward/backward and an Adam step on the real
nets. The same run also times the network step alone (on one fixed batch) and the sampling
alone, interleaved iteration by iteration so load changes on a shared machine hit all three.

Usage::

    .venv/bin/python bench/bench_train.py                 # paper-size nets, batch 64
    .venv/bin/python bench/bench_train.py --width 0.25 --steps 10 --threads 1
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

# the synthetic transitions are the tests' fixture (tests/synthetic.py), not library code
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=15, help="timed iterations (after 2 warm-up ones)")
    ap.add_argument("--transitions", type=int, default=400, help="synthetic transitions in the store")
    ap.add_argument("--width", type=float, default=1.0, help="NetConfig.width (1.0: the paper's nets)")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    from torchrl_pp.data.buffer import TrainingSampler, TransitionStore
    from torchrl_pp.nets import NetConfig, PickPlaceNets, make_training_graph
    from torchrl_pp.objectives.loss import DEFAULT_LR, PickPlaceLoss
    from synthetic import make_synthetic_transitions

    folder = tempfile.mkdtemp(prefix="bench_train_")
    store = TransitionStore(folder, capacity=max(1000, args.transitions))
    store.extend(make_synthetic_transitions(args.transitions, steps_per_episode=5, success_rate=0.9,
                                            clutter=2, seed=0))
    sampler = TrainingSampler(store, batch_size=args.batch, seed=0)
    nets = PickPlaceNets(NetConfig(width=args.width)).train()
    loss = PickPlaceLoss(make_training_graph(nets))
    optim = torch.optim.Adam(nets.parameters(), lr=DEFAULT_LR)
    fixed = sampler.sample()

    def step(batch):
        out = loss(batch)
        total = out["loss_grasp"] + out["loss_place"] + out["loss_merge"]
        optim.zero_grad(set_to_none=True)
        total.backward()
        optim.step()

    t_sample, t_pipe_step, t_net = [], [], []
    for i in range(args.steps + 2):
        t0 = time.perf_counter()
        b = sampler.sample()
        t1 = time.perf_counter()
        step(b)
        t2 = time.perf_counter()
        step(fixed)
        t3 = time.perf_counter()
        if i >= 2:
            t_sample.append(t1 - t0)
            t_pipe_step.append(t2 - t1)
            t_net.append(t3 - t2)

    B = args.batch
    med = statistics.median
    full = [a + b for a, b in zip(t_sample, t_pipe_step)]
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, load avg {os.getloadavg()[0]:.1f}, "
          f"width {args.width}, batch {B}, {args.steps} steps, store of {len(store)} transitions (memmap)")
    print(f"{'':32s}{'median ms':>10s}{'samples/s':>11s}")
    print(f"{'pipeline + network step':32s}{1e3 * med(full):10.1f}{B / med(full):11.1f}")
    print(f"{'network step alone':32s}{1e3 * med(t_net):10.1f}{B / med(t_net):11.1f}")
    print(f"{'sampling alone (buffer+types)':32s}{1e3 * med(t_sample):10.1f}{B / med(t_sample):11.1f}")
    print(f"pipeline share of a training step: {100 * med(t_sample) / med(full):.1f} %")


if __name__ == "__main__":
    main()
