"""Audit a run's training samples against the paper's definitions (§III-C): ``torchrl-pp audit``.

Draws batches from a run's transition store with the run's own sampler (the recipe's mix,
jiggles and options, read from ``config.yaml``; for a store without a run, the recipes' default
sampler), and counts, per sample type:

* its share of the batch and of the place-valid samples (the ones the NCE terms of eq. 1 see);
* positives that show the object at its place pose: the target window keeps at least
  :data:`~torchrl_pp.data.samples.KEPT_SHARE` of what the source's own place added there
  (:func:`~torchrl_pp.data.samples.placed_object_kept`);
* negatives that differ from their positive: the place pair is not the source's real
  hindsight pair, or the grasp window not its executed grasp's (all three windows within 1 mm of
  them everywhere would make the same input both a positive and a negative);
* goal negatives whose goal shows an object (:func:`~torchrl_pp.geometry.shows_object`);
* samples whose grasp label comes from a grasp that was tried (``action_safe``).

It also counts how often the transition key ``(bin_episode, bin_step)`` repeats in the store,
and draws a picture sheet of samples: grasp window, place window, target window and label.
Only the stored pictures, poses and labels are read, so a store recorded on a real cell is
audited the same way.

Examples:
    >>> import logging, tempfile
    >>> logging.getLogger("torchrl").setLevel(logging.WARNING)  # no storage notes in the example's output
    >>> from torchrl_pp.data.buffer import TransitionStore
    >>> folder = tempfile.mkdtemp()
    >>> import torch
    >>> from tensordict import TensorDict
    >>> n = 32  # transitions, bin episodes of 4 actions: each grasps a box and puts it at the place pose (the centre)
    >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
    >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
    >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
    ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
    ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
    ...              "bin_episode": torch.arange(n) // 4, "bin_step": torch.arange(n) % 4}}, [n])
    >>> TransitionStore(folder, capacity=64).extend(data)
    >>> report = audit_store(folder, batches=1, batch_size=32, seed=0)
    >>> report["transitions"], report["unique_keys"]
    (32, 32)
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from torchrl_pp import geometry
from torchrl_pp import keys as K
from torchrl_pp.errors import UserError
from torchrl_pp.keys import SampleType

if TYPE_CHECKING:
    import argparse

    from tensordict import TensorDictBase

__all__ = ["audit_store", "audit_cli", "format_audit", "sample_sheet"]

_POSITIVES = (SampleType.HINDSIGHT, SampleType.FURTHER_HINDSIGHT)
_SAME_PAIR = 0.001  # m: windows this close everywhere are the same picture up to noise-free rounding


def _open(path: Path):
    """The run's store and sampler: ``(store, sampler, what)``."""
    from torchrl_pp.data.buffer import TransitionStore

    path = Path(path)
    if not (path / "config.yaml").is_file() and (path.parent / "config.yaml").is_file():
        path = path.parent  # a run's buffer/ folder: audit it with the run's own sampler
    run_cfg = path / "config.yaml"
    buffer = path / "buffer" if run_cfg.is_file() else path
    if not (buffer / "buffer_metadata.json").is_file():
        raise UserError(f"'{path}' holds no transition store (no buffer_metadata.json).",
                        "give a run folder (runs/NAME-...) or its buffer/ folder")
    store = TransitionStore(buffer, capacity=_capacity(buffer))
    if len(store) == 0:
        raise UserError(f"the store in '{buffer}' is empty.", "audit a run that has collected actions")
    if run_cfg.is_file():
        from torchrl_pp.config.recipe import load_recipe
        from torchrl_pp.data.recipe_sampler import make_training_sampler

        cfg = load_recipe(str(run_cfg), [])
        return store, make_training_sampler(cfg, store.buffer), f"run {path.name} (recipe {cfg.run.name})"
    from torchrl_pp.config.recipe import RecipeConfig
    from torchrl_pp.data.recipe_sampler import make_training_sampler

    # no recipe beside it: the sampler every recipe starts from (train.sample_mix's default)
    return store, make_training_sampler(RecipeConfig(), store.buffer), f"buffer {buffer} (the default sample mix)"


def _capacity(buffer: Path) -> int:
    meta = json.loads((buffer / "buffer_metadata.json").read_text())
    for key in ("max_size", "capacity"):
        found = _find(meta, key)
        if found:
            return int(found)
    return 100_000


def _find(tree, key):
    if isinstance(tree, dict):
        if key in tree and isinstance(tree[key], int):
            return tree[key]
        for v in tree.values():
            out = _find(v, key)
            if out:
                return out
    return None


def _source_windows(index, rows: torch.Tensor):
    """The sources' real samples: the hindsight pair at the executed place pose, the grasp window at
    the executed grasp pose, and the goal image."""
    data = index.data()
    pose = torch.as_tensor(data.get(K.PLACE_POSE)[rows]).float()
    before = geometry.crop_windows(torch.as_tensor(data.get(K.PLACE_IMAGE)[rows]).float(), pose)
    result = geometry.crop_windows(torch.as_tensor(data.get(("next", K.RESULT_IMAGE))[rows]).float(), pose)
    grasp = geometry.crop_windows(torch.as_tensor(data.get(K.GRASP_IMAGE)[rows]).float(),
                                  torch.as_tensor(data.get(K.GRASP_POSE)[rows]).float())
    goal = torch.as_tensor(data.get(K.GOAL_IMAGE)[rows]).float()
    return before, result, grasp, goal


def audit_store(path: Path | str, *, batches: int = 8, batch_size: int = 128, seed: int = 0) -> dict:
    """Audit the samples a run's sampler draws; returns the report as a dict (see the module).

    Args:
        path: a run folder (its ``config.yaml`` gives the sampler) or a transition-store folder.
        batches: batches drawn.
        batch_size: samples per batch.
        seed: the sampler's draws.
    """
    from torchrl_pp.data.samples import placed_object_kept, transition_key

    store, sampler, what = _open(Path(path))
    sampler.reseed(seed)
    index = sampler.index.refresh()
    n = len(index)
    keys = transition_key(index.episode, index.step)
    per: dict[str, dict] = {}
    kept_batches = []
    total = valid_total = 0
    for _ in range(batches):
        b = sampler.sample(batch_size)
        kept_batches.append(b)
        rows = b.get("index").long()
        before, result, grasp, goal = _source_windows(index, rows)
        stype = b.get(K.SAMPLE_TYPE).long()
        valid = b.get(K.PLACE_VALID).reshape(-1).bool()
        gvalid = b.get(K.GRASP_VALID, torch.ones_like(valid)).reshape(-1).bool()
        place_w, target_w = b.get(K.PLACE_WINDOW), b.get(K.TARGET_WINDOW)
        kept = placed_object_kept(before, result, target_w)
        # a negative differs from its source's positive in the place pair or, for the types that change
        # the grasp side (other grasp, grasp jiggle), in the grasp window
        same_pair = (((place_w - before).abs().amax((1, 2, 3)) < _SAME_PAIR)
                     & ((target_w - result).abs().amax((1, 2, 3)) < _SAME_PAIR)
                     & ((b.get(K.GRASP_WINDOW) - grasp).abs().amax((1, 2, 3)) < _SAME_PAIR))
        goal_shown = geometry.shows_object(goal)
        total += len(b)
        valid_total += int(valid.sum())
        for t in SampleType:
            m = stype == int(t)
            if not bool(m.any()):
                continue
            row = per.setdefault(t.name.lower(), dict(samples=0, place_valid=0, grasp_tried=0, positives=0,
                                                      show_object=0, negatives=0, differ=0, goals=0,
                                                      goal_shows_object=0))
            mv = m & valid
            row["samples"] += int(m.sum())
            row["place_valid"] += int(mv.sum())
            row["grasp_tried"] += int((m & gvalid).sum())
            if t in _POSITIVES:
                row["positives"] += int(mv.sum())
                row["show_object"] += int((mv & kept).sum())
            else:
                row["negatives"] += int(mv.sum())
                row["differ"] += int((mv & ~same_pair).sum())
            if t == SampleType.GOAL:
                row["goals"] += int(mv.sum())
                row["goal_shows_object"] += int((mv & goal_shown).sum())
    for row in per.values():
        row["share_of_batch"] = row["samples"] / max(1, total)
        row["share_of_place_valid"] = row["place_valid"] / max(1, valid_total)
    refused = int((~index.safe).sum())
    report = dict(source=what, transitions=n, unique_keys=int(torch.unique(keys).numel()),
                  refused_actions=refused, samples=total, place_valid=valid_total, types=per)
    report["_batch"] = torch.cat(kept_batches)[: min(total, 48)]
    return report


def format_audit(report: dict) -> str:
    """The report as a text table (the CLI prints it)."""
    lines = [f"{report['source']}: {report['transitions']} transitions, {report['unique_keys']} distinct "
             f"(bin_episode, bin_step) keys, {report['refused_actions']} refused actions; "
             f"{report['samples']} samples drawn, {report['place_valid']} place-valid",
             "",
             f"{'type':<20} {'batch':>6} {'valid':>6} {'grasp tried':>12} {'positives showing the object':>29} "
             f"{'negatives unlike their positive':>32} {'goals showing an object':>24}"]

    def frac(a, b):
        return f"{a}/{b}" if b else "-"

    for name, r in report["types"].items():
        lines.append(f"{name:<20} {r['share_of_batch']:>6.1%} {r['share_of_place_valid']:>6.1%} "
                     f"{frac(r['grasp_tried'], r['samples']):>12} {frac(r['show_object'], r['positives']):>29} "
                     f"{frac(r['differ'], r['negatives']):>32} {frac(r['goal_shows_object'], r['goals']):>24}")
    dup = report["transitions"] - report["unique_keys"]
    lines += ["", "keys: unique" if dup == 0 else f"keys: {dup} transitions repeat another's (bin_episode, bin_step)"]
    return "\n".join(lines)


def sample_sheet(batch: TensorDictBase, path: Path | str, *, rows: int = 16, scale: int = 3) -> Path:
    """A PNG of drawn samples: grasp, place and target window and the label, one sample per line."""
    import cv2

    from torchrl_pp.data.samples import TRAINING_KEYS  # noqa: F401  (the keys drawn here)

    n = min(rows, len(batch))
    tiles = []
    for i in range(n):
        parts = []
        for key in (K.GRASP_WINDOW, K.PLACE_WINDOW, K.TARGET_WINDOW):
            w = batch.get(key)[i, 0].float().numpy()
            img = np.clip(w / 0.06, 0, 1) * 255  # heights 0-6 cm
            img = cv2.resize(img.astype(np.uint8), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            parts.append(cv2.applyColorMap(img, cv2.COLORMAP_VIRIDIS))
            parts.append(np.full((img.shape[0], 4, 3), 255, np.uint8))
        t = SampleType(int(batch.get(K.SAMPLE_TYPE)[i]))
        label = (f"{t.name.lower()}  C={int(batch.get(K.CONTRASTIVE_LABEL)[i])}  "
                 f"grasp={int(batch.get(K.GRASP_LABEL)[i])}  "
                 f"{'place-valid' if bool(batch.get(K.PLACE_VALID)[i]) else 'grasp only'}")
        text = np.full((parts[0].shape[0], 330, 3), 255, np.uint8)
        cv2.putText(text, label, (6, parts[0].shape[0] // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                    cv2.LINE_AA)
        tiles.append(np.concatenate(parts + [text], 1))
        tiles.append(np.full((3, tiles[-1].shape[1], 3), 255, np.uint8))
    head = np.full((22, tiles[0].shape[1], 3), 255, np.uint8)
    cv2.putText(head, "grasp window | place window | target window | label", (6, 15), cv2.FONT_HERSHEY_SIMPLEX,
                0.45, (0, 0, 0), 1, cv2.LINE_AA)
    sheet = np.concatenate([head] + tiles, 0)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), sheet)
    return path


def audit_cli(args: argparse.Namespace) -> None:
    """``torchrl-pp audit PATH [--batches N] [--batch-size B] [--out DIR] [--seed S]``."""
    if args.batches < 1 or args.batch_size < 1:
        raise UserError("--batches and --batch-size must be at least 1.", "e.g. --batches 8 --batch-size 128")
    report = audit_store(args.path, batches=args.batches, batch_size=args.batch_size, seed=args.seed)
    batch = report.pop("_batch")
    path = Path(args.path)
    out = Path(args.out) if args.out else path / "audit"
    out.mkdir(parents=True, exist_ok=True)
    (out / "audit.json").write_text(json.dumps(report, indent=2))
    sheet = sample_sheet(batch, out / "samples.png")
    print(format_audit(report))
    print(f"\nwrote {out / 'audit.json'} and {sheet}")
