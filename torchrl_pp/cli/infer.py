"""``torchrl-pp infer CHECKPOINT --grasp IMG --place IMG --goal IMG``: one planned action and its picture."""
from __future__ import annotations

import json

import torch

from torchrl_pp.data.images import load_heightmap
from torchrl_pp.errors import UserError
from torchrl_pp.nets.model_io import load_model


def infer_cli(args) -> None:
    """``torchrl-pp infer CHECKPOINT --grasp G --place P --goal Q [--profile NAME|FILE] [profile.FIELD=VALUE ...]``.

    The plan acts as the model's profile says (``--profile`` another, with overrides): its proposals, selection,
    re-ranking, alignment, goal prior; the cell's options (the look under the hand, the guarded place, the
    set-backs) and the avoided grasps need a cell and act in ``eval``, not in one plan.
    """
    from torchrl_pp.eval.suite import resolve_profile
    from torchrl_pp.policy.inference import PickPlacePolicy
    from torchrl_pp.record.pictures import inference_picture, save_png

    model = load_model(args.checkpoint)
    channels = model.nets.config.in_channels
    pol_cfg = model.recipe.get("policy", {})
    profile = resolve_profile(model, getattr(args, "profile", None), getattr(args, "overrides", None) or [])
    imgs = [load_heightmap(getattr(args, k), channels=channels, what=f"--{k}") for k in ("grasp", "place", "goal")]
    policy = PickPlacePolicy.from_profile(model.nets, profile, rotations=int(pol_cfg.get("rotations", 37)),
                                          alpha=float(pol_cfg.get("alpha", 6.0)), keep_maps=True,
                                          generator=torch.Generator().manual_seed(0))
    fine = _fine_pictures(args, policy.align_place or policy.goal_prior > 0)
    plan = policy.plan(*imgs, fine_images=fine)
    save_png(args.out, inference_picture(plan, *imgs, policy=policy))
    g, p = plan["grasp_pose"].tolist(), plan["place_pose"].tolist()
    print(json.dumps({
        "grasp": {"x": g[0], "y": g[1], "z": g[2], "theta": g[3], "primitive": int(plan["grasp_primitive"])},
        "place": {"x": p[0], "y": p[1], "z": p[2], "theta": p[3]},
        **({"goal_match": _goal_match(plan["goal_match"])} if "goal_match" in plan else {}),
        "psi": float(plan["psi"][0]), "xi": float(plan["xi"][0]), "score": float(plan["score"][0]),
        "profile": profile.describe(),
        "units": "metres and radians in each bin's frame (torchrl_pp.geometry)", "picture": str(args.out),
    }, indent=2))


def _goal_match(xy):
    """The goal prior's match the grasp was kept near, ``None`` where there was none (NaN)."""
    x, y = (float(v) for v in xy)
    return None if x != x else {"x": x, "y": y}


def _fine_pictures(args, read: bool):
    """``--fine-grasp/--fine-place/--fine-goal``: the three fine pictures for the place alignment and the goal
    prior, or ``None``."""
    names = ("grasp", "place", "goal")
    paths = [getattr(args, f"fine_{k}", None) for k in names]
    if not any(paths):
        return None
    if not all(paths):
        missing = ", ".join(f"--fine-{k}" for k, p in zip(names, paths) if not p)
        raise UserError(f"--fine-grasp, --fine-place and --fine-goal go together: {missing} is missing.",
                        "give all three fine pictures, or none")
    if not read:
        raise UserError("the fine pictures are read by the place alignment and the goal prior only, both off in the profile.",
                        "add profile.align_place=true or profile.goal_prior_mm=MM, or drop the fine pictures")
    fine = tuple(load_heightmap(p, size=None, what=f"--fine-{k}") for k, p in zip(names, paths))
    if len({f.shape for f in fine}) != 1:
        raise UserError(f"the fine pictures differ in size ({', '.join(str(tuple(f.shape)) for f in fine)}).",
                        "give the three at the same resolution")
    return fine
