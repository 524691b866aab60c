"""How sharply do the Merge NN and the Place NN rank the executed place pose? A diagnostic.

For held-out successful transitions (a buffer the model did not train on), the hindsight pair
(place-before and result windows at the executed place pose, with the grasp window) is a
positive. This script cuts the same pair again at the pose turned by ``delta`` degrees, or moved
by ``d`` mm in a random direction, and prints for each perturbation and each net (the Merge NN's
``xi`` logit, the Place NN's ``xi_p`` logit, which ignores the grasp):

- ``mean change``: the logit at the perturbed pose minus the logit at the executed one
  (negative: the net prefers the executed pose);
- ``P(executed > perturbed)``: how often the executed pose scores higher (0.5: blind to it).

A net that picks the rotation must fall off on both sides of ``delta = 0``. Objects whose
symmetry period is below twice the largest turn (the cylinder: continuous) are left out, using
the simulator's label ``("next", "object_id")`` and the model's object set.

``--half-turn`` adds two rows on the objects without any symmetry (period 360 deg): the place
pair turned by 180 deg, and the grasp window turned by 180 deg (the same physical grasp seen
from the other side, so the object would end up the other way round). Only the Merge NN can
tell these from the executed action; a blind one scores them 0.5.

Usage::

    python scripts/diagnostics/pose_sensitivity.py models/general.pt runs/paperC/buffer:0:500
"""
from __future__ import annotations

import argparse
import math

import torch

from torchrl_pp import geometry as geo
from torchrl_pp import keys as K
from torchrl_pp.data.buffer import successful_rows
from torchrl_pp.nets import make_training_graph
from torchrl_pp.nets.model_io import load_model

OBJECT_ID = ("next", K.OBJECT_ID)


def rotation_periods(td, object_set) -> torch.Tensor:
    """Each transition's symmetry period in degrees (0: continuous, 360: none)."""
    from torchrl_pp.envs import make_object_set

    catalogue = make_object_set(object_set)
    order = torch.tensor([catalogue[int(i)].symmetry for i in td.get(OBJECT_ID).flatten()])
    return torch.where(order == 0, torch.zeros(()), 360.0 / order.clamp_min(1))


def sensitivity(model, spec: str, *, turns=(3.4, 5, 10, 20, 30), moves=(1, 2, 3, 5, 10), limit: int = 300,
                seed: int = 0, object_set: str | None = None, half_turn: bool = False) -> dict:
    """``{perturbation: {net: (mean logit change, P(executed > perturbed))}}``, plus ``"n"``.

    Args:
        model: a model file or anything :func:`~torchrl_pp.nets.model_io.load_model` takes.
        spec: held-out buffer, ``PATH[:LO:HI]``.
        turns: rotations in degrees, each applied with a random sign.
        moves: translations in mm, each in a random direction.
        limit: successful transitions scored.
        seed: the draws.
        object_set: the catalogue of ``("next", "object_id")`` (default: the model's recipe's);
            ``"none"`` keeps every transition.
        half_turn: also score half turns of the place pair and of the grasp window, on the
            objects without symmetry (``"n half turn"`` of them).
    """
    loaded = load_model(model)
    graph = make_training_graph(loaded.nets.eval())
    index, rows = successful_rows(spec, limit=limit, seed=seed)
    td = index.data()[rows]
    if object_set is None:
        object_set = (loaded.recipe or {}).get("env", {}).get("object_set", "primitives")
    asymmetric = None
    if object_set != "none" and OBJECT_ID in td.keys(True):
        period = rotation_periods(td, object_set)
        keep = period >= 2 * max(turns, default=0.0)
        td, asymmetric = td[keep.numpy()], (period == 360)[keep]
    gen = torch.Generator().manual_seed(seed + 1)
    pose = td[K.PLACE_POSE].float()
    place, result = td[K.PLACE_IMAGE].float(), td["next", K.RESULT_IMAGE].float()
    grasp = geo.crop_windows(td[K.GRASP_IMAGE].float(), td[K.GRASP_POSE].float())

    def logits(p, grasp_window=None):
        with torch.no_grad():
            out = graph(td.empty().update({K.GRASP_WINDOW: grasp if grasp_window is None else grasp_window,
                                           K.PLACE_WINDOW: geo.crop_windows(place, p),
                                           K.TARGET_WINDOW: geo.crop_windows(result, p)}))
        return {"merge xi": out[K.MERGE_REWARD].flatten(), "place xi_p": out[K.PLACE_REWARD].flatten()}

    base = logits(pose)
    rows = {"n": int(pose.shape[0])}
    sign = torch.where(torch.rand(pose.shape[0], generator=gen) < 0.5, -1.0, 1.0)
    perturbed = {}
    for d in turns:
        q = pose.clone()
        q[:, -1] += sign * math.radians(d)
        perturbed[f"turned {d:g} deg"] = q
    for d in moves:
        a = torch.rand(pose.shape[0], generator=gen) * 2 * math.pi
        q = pose.clone()
        q[:, 0] += d / 1000 * torch.cos(a)
        q[:, 1] += d / 1000 * torch.sin(a)
        perturbed[f"moved {d:g} mm"] = q
    def compare(out, m):
        return {k: (float((out[k][m] - base[k][m]).mean()), float((base[k][m] > out[k][m]).float().mean())) for k in base}

    everything = torch.ones(pose.shape[0], dtype=torch.bool)
    for name, q in perturbed.items():
        rows[name] = compare(logits(q), everything)
    if half_turn and asymmetric is not None and bool(asymmetric.any()):
        rows["n half turn"] = int(asymmetric.sum())
        q = pose.clone()
        q[:, -1] += math.pi
        rows["place turned 180"] = compare(logits(q), asymmetric)
        g = td[K.GRASP_POSE].float().clone()
        g[:, -1] += math.pi
        rows["grasp turned 180"] = compare(logits(pose, grasp_window=geo.crop_windows(td[K.GRASP_IMAGE].float(), g)),
                                           asymmetric)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("model", help="Model file or run folder.")
    ap.add_argument("buffer", help="Held-out buffer, PATH[:LO:HI] (a run's buffer/ folder, a range of it).")
    ap.add_argument("--limit", type=int, default=300, help="Successful transitions scored.")
    ap.add_argument("--seed", type=int, default=0, help="Seed of the draws.")
    ap.add_argument("--objects", default=None, help="Object set of the buffer's object_id (default: the model's; none: keep all).")
    ap.add_argument("--turns", type=float, nargs="*", default=[3.4, 5, 10, 20, 30],
                    help="Turns in degrees (objects whose symmetry period is below twice the largest are left out).")
    ap.add_argument("--moves", type=float, nargs="*", default=[1, 2, 3, 5, 10], help="Moves in mm.")
    ap.add_argument("--half-turn", action="store_true", help="Also score half turns of the place pair and of the grasp window (objects without symmetry).")
    a = ap.parse_args()
    torch.set_num_threads(1)
    rows = sensitivity(a.model, a.buffer, turns=tuple(a.turns), moves=tuple(a.moves), limit=a.limit, seed=a.seed,
                       object_set=a.objects, half_turn=a.half_turn)
    print(f"{a.model} on {a.buffer}: {rows.pop('n')} held-out hindsight pairs"
          + (f", {rows.pop('n half turn')} of objects without symmetry" if "n half turn" in rows else ""))
    print(f"{'':18s} {'merge xi: change, P(executed >)':>32s} {'place xi_p: change, P(executed >)':>36s}")
    for name, r in rows.items():
        (mc, mp), (pc, pp) = r["merge xi"], r["place xi_p"]
        print(f"{name:18s} {mc:+16.3f} {mp:12.2f} {pc:+20.3f} {pp:12.2f}")


if __name__ == "__main__":
    main()
