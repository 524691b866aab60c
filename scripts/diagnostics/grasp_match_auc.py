"""Does the Merge NN check that the grasped object is the one the result shows? A diagnostic.

In clutter the system must grasp the object of the goal's type: the Merge NN is the only net
that sees both the grasp window and the place pair. This script scores held-out transitions
(a buffer the model did not train on) under several pairings and prints, for the Merge NN's
``xi`` and the Place NN's ``xi_p``, the AUC of true hindsight against each negative:

- ``augmented_hindsight``: the place pair moved by >= 1 mm and 3.4 deg (precision);
- ``other_hindsight``: another bin episode's result as target (the authors' negative);
- ``other_grasp``: the real place pair with another episode's grasp window
  (:class:`~torchrl_pp.data.samples.OtherGraspSample`): AUC 0.5 means the net ignores which
  object is in the hand. ``xi_p`` sees no grasp, so it must read 0.5 there.

Rows are split by the number of objects in the grasp bin at that action (isolation and
clutter). Make a held-out buffer with a seed the model never saw, e.g.::

    torchrl-pp train quickstart --run-dir runs/heldout --no-eval run.seed=777 \\
        collect.total_actions=350 exploration.bootstrap_actions=350 \\
        'curriculum=[{until_actions: 150, num_objects: 1}, {until_actions: 0, num_objects: 6}]'

Usage::

    python scripts/diagnostics/grasp_match_auc.py models/general.pt runs/heldout/buffer --split 150
"""
from __future__ import annotations

import argparse

import torch

from torchrl_pp import keys as K
from torchrl_pp.data.buffer import make_transition_buffer
from torchrl_pp.nets import make_training_graph
from torchrl_pp.nets.model_io import load_model
from torchrl_pp.data.samples import (
    AugmentedHindsightSample,
    HindsightSample,
    OtherGraspSample,
    OtherHindsightSample,
    TransitionIndex,
)


def auc(pos: torch.Tensor, neg: torch.Tensor) -> float:
    """P(score of a positive > score of a negative), ties counted half."""
    d = pos[:, None] - neg[None, :]
    return float((d > 0).float().mean() + 0.5 * (d == 0).float().mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="Model file or run folder.")
    ap.add_argument("buffer", help="Held-out transition buffer (a run's buffer/ folder).")
    ap.add_argument("--split", type=int, default=None,
                    help="Storage index where the clutter part of the buffer begins (default: no split).")
    ap.add_argument("--max-samples", type=int, default=512, help="Successful transitions scored per part.")
    ap.add_argument("--seed", type=int, default=0, help="Seed of the draws.")
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    torch.set_num_threads(1)
    graph = make_training_graph(load_model(a.model).nets.eval())
    buf = make_transition_buffer(a.buffer, resume=True)
    index = TransitionIndex(buf).refresh()
    data = index.data()
    n = len(index)
    parts = {"all": (0, n)} if a.split is None else {"isolation": (0, a.split), "clutter": (a.split, n)}
    types = {
        "augmented_hindsight": AugmentedHindsightSample(seed=a.seed + 1),
        "other_hindsight": OtherHindsightSample(source=index, seed=a.seed + 2),
        "other_grasp": OtherGraspSample(source=index, seed=a.seed + 3),
    }
    print(f"{a.model} on {a.buffer} ({n} transitions)")
    for part, (lo, hi) in parts.items():
        ok = torch.zeros(n, dtype=torch.bool)
        ok[lo:hi] = index.success[lo:hi]
        rows = torch.nonzero(ok).flatten()
        rows = rows[torch.randperm(rows.numel())[: a.max_samples]]
        if rows.numel() == 0:
            print(f"  {part}: no successful grasps")
            continue
        src = data[rows]

        def score(transform):
            td = transform(src.clone())
            with torch.no_grad():
                out = graph(td.select(K.GRASP_WINDOW, K.PLACE_WINDOW, K.TARGET_WINDOW).clone())
            keep = td.get(K.PLACE_VALID).flatten()
            return out[K.MERGE_REWARD].flatten()[keep], out[K.PLACE_REWARD].flatten()[keep]

        pos_m, pos_p = score(HindsightSample())
        print(f"  {part} (n = {rows.numel()} successful grasps):")
        for name, tr in types.items():
            m, p = score(tr)
            print(f"    hindsight vs {name:20s} AUC merge xi {auc(pos_m, m):.2f}   place xi_p {auc(pos_p, p):.2f}")


if __name__ == "__main__":
    main()
