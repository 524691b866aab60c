"""Do the nets' embeddings know which object is in the hand? A diagnostic for clutter and selection.

In clutter and in the selection experiment the system must grasp the object the goal shows.
Only the Merge NN compares the two, and it sees nothing but ``z_g - z_p``: the Grasp NN's
embedding of the grasp window and the Place NN's embedding of the (place-before, result)
pair. If those embeddings do not carry the object's type, no Merge NN can match them.

This script measures that with the simulator's label of the grasped object
(``("next", "object_id")``, the catalogue index; the training never reads it):

- ``linear probe``: a logistic regression from ``z_g``, ``z_p`` and ``z_g - z_p`` to the type,
  fitted on the successful grasps of one buffer and scored on another (held-out) one;
- ``supervised CNN`` (``--supervised``): a small CNN trained on the type from the raw 32 x 32
  windows (grasp window; place pair), same split. It is an upper bound of what the windows
  hold at this resolution and with these neighbours, not a part of the method.

One column per held-out buffer given with ``--test`` (``PATH[:LO:HI]``, a range of storage
indices), e.g. a run's isolation and clutter stages; chance (the most frequent type) is the
first row.

Usage::

    python scripts/diagnostics/embedding_type_probe.py models/general.pt --train runs/paperF/buffer \\
        --test runs/paperF/buffer:3000:4500 runs/paperK/buffer --supervised
"""
from __future__ import annotations

import argparse
import time

import torch
import torch.nn as nn

from torchrl_pp import keys as K
from torchrl_pp.data.buffer import successful_rows
from torchrl_pp.data.samples import HindsightSample
from torchrl_pp.nets import make_training_graph
from torchrl_pp.nets.model_io import load_model

OBJECT_ID = ("next", K.OBJECT_ID)


def successful_windows(spec: str, *, limit: int, seed: int):
    """Hindsight windows and the object label of up to ``limit`` successful grasps of ``PATH[:LO:HI]``."""
    index, rows = successful_rows(spec, limit=limit, seed=seed)
    parts = []
    for s in range(0, rows.numel(), 500):  # the images of 500 transitions at a time
        td = HindsightSample()(index.data()[rows[s:s + 500]])
        parts.append(td.select(K.GRASP_WINDOW, K.PLACE_WINDOW, K.TARGET_WINDOW, OBJECT_ID))
    return torch.cat(parts)


def embeddings(graph, td):
    with torch.no_grad():
        out = graph(td.select(K.GRASP_WINDOW, K.PLACE_WINDOW, K.TARGET_WINDOW).clone())
    zg, zp = out[K.GRASP_EMBEDDING], out[K.PLACE_EMBEDDING]
    return {"z_g": zg, "z_p": zp, "z_g - z_p": zg - zp}


def fit_and_score(make, xtr, ytr, tests, *, classes: int, epochs: int, batch: int, lr: float, augment=None):
    """Train ``make()`` on ``(xtr, ytr)`` with cross-entropy; accuracy on each ``(x, y)`` of ``tests``."""
    dims = [d for d in range(xtr.dim()) if d != 1]  # per feature, or per image channel
    mu, sd = xtr.mean(dims, keepdim=True), xtr.std(dims, keepdim=True) + 1e-6
    net = make(xtr.shape[1:], classes)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=1e-4)
    for _ in range(epochs):
        net.train()
        for b in torch.randperm(xtr.shape[0]).split(batch):
            xb = (xtr[b] - mu) / sd
            if augment is not None:
                xb = augment(xb)
            opt.zero_grad()
            nn.functional.cross_entropy(net(xb), ytr[b]).backward()
            opt.step()
    net.eval()
    with torch.no_grad():
        return [float((net((x - mu) / sd).argmax(1) == y).float().mean()) for x, y in tests]


def linear(shape, classes):
    return nn.Linear(shape[0], classes)


def small_cnn(shape, classes):
    c = shape[0]
    return nn.Sequential(
        nn.Conv2d(c, 32, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
        nn.Conv2d(32, 64, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
        nn.Conv2d(64, 64, 3, padding=1), nn.ReLU(), nn.AdaptiveAvgPool2d(1), nn.Flatten(),
        nn.Linear(64, classes),
    )


def quarter_turns(x):
    """The type does not depend on the window's orientation: train on random quarter turns."""
    return torch.rot90(x, int(torch.randint(4, ())), (2, 3))


def probe(model, train: list[str], test: list[str], *, limit: int = 4000, supervised: bool = False,
          epochs: int = 20, seed: int = 0) -> dict:
    """``{row name: [accuracy per test buffer]}``, plus ``"n"`` (grasps per test buffer)."""
    torch.manual_seed(seed)
    graph = make_training_graph(load_model(model).nets.eval())
    tr = torch.cat([successful_windows(s, limit=limit, seed=seed) for s in train])
    tests = [successful_windows(s, limit=limit, seed=seed + 1) for s in test]
    ytr, yte = tr[OBJECT_ID].flatten(), [t[OBJECT_ID].flatten() for t in tests]
    classes = int(max([ytr.max()] + [y.max() for y in yte])) + 1
    majority = torch.bincount(ytr, minlength=classes).argmax()
    rows = {"n": [y.numel() for y in yte], "chance (most frequent type)": [float((y == majority).float().mean()) for y in yte]}
    etr, ete = embeddings(graph, tr), [embeddings(graph, t) for t in tests]
    for name in etr:
        rows[f"linear probe on {name}"] = fit_and_score(
            linear, etr[name], ytr, [(e[name], y) for e, y in zip(ete, yte)],
            classes=classes, epochs=200, batch=ytr.numel(), lr=1e-2)
    if supervised:
        windows = {"grasp window": lambda t: t[K.GRASP_WINDOW],
                   "place pair (before, result)": lambda t: torch.cat([t[K.PLACE_WINDOW], t[K.TARGET_WINDOW]], 1)}
        for name, pick in windows.items():
            rows[f"supervised CNN on {name}"] = fit_and_score(
                small_cnn, pick(tr), ytr, [(pick(t), y) for t, y in zip(tests, yte)],
                classes=classes, epochs=epochs, batch=64, lr=1e-3, augment=quarter_turns)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="Model file or run folder.")
    ap.add_argument("--train", nargs="+", required=True, help="Buffers (PATH[:LO:HI]) to fit the probes on.")
    ap.add_argument("--test", nargs="+", required=True, help="Held-out buffers (PATH[:LO:HI]), one column each.")
    ap.add_argument("--limit", type=int, default=4000, help="Successful grasps read per buffer.")
    ap.add_argument("--supervised", action="store_true", help="Also train the small CNN on the raw windows.")
    ap.add_argument("--epochs", type=int, default=20, help="Epochs of the supervised CNN.")
    ap.add_argument("--seed", type=int, default=0, help="Seed of the draws and the probes.")
    a = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    rows = probe(a.model, a.train, a.test, limit=a.limit, supervised=a.supervised, epochs=a.epochs, seed=a.seed)
    print(f"{a.model}; type accuracy on the held-out grasps of: "
          + ", ".join(f"{s} (n = {n})" for s, n in zip(a.test, rows.pop("n"))))
    for name, accs in rows.items():
        print(f"  {name:42s}" + "".join(f"{v:8.2f}" for v in accs))
    print(f"  ({time.time() - t0:.0f} s)")


if __name__ == "__main__":
    main()
