"""Saving and loading trained models: one ``model.pt`` that ``eval`` and ``infer`` take.

A model file holds the nets' config and weights (:meth:`PickPlaceNets.checkpoint`), the
resolved recipe it was trained with, a few facts about the run (actions, wall time) and, where it was
given one, its default profile (:mod:`torchrl_pp.config.profile`): how ``eval`` and ``infer`` act with it unless
told ``--profile``. A file without one (written before profiles, or by a training run) acts with its
recipe's inference fields over the paper's cell (:func:`~torchrl_pp.config.profile.recipe_profile`).
``load_model`` accepts a model file, a run folder (its ``model.pt``), a run's
``checkpoints/`` folder, or one checkpoint in it (to evaluate any of them), and turns every
problem into a one-line :class:`UserError`.

Examples:
    >>> import tempfile, os
    >>> from torchrl_pp.nets import NetConfig, PickPlaceNets
    >>> d = tempfile.mkdtemp()
    >>> p = save_model(os.path.join(d, "model.pt"), PickPlaceNets(NetConfig(width=0.25)), recipe={})
    >>> load_model(p).nets.config.width
    0.25
    >>> from torchrl_pp.config.profile import load_profile, model_profile
    >>> q = save_model(os.path.join(d, "aligned.pt"), PickPlaceNets(NetConfig(width=0.25)), recipe={},
    ...                profile=load_profile("aligned"))
    >>> model_profile(load_model(q)).name, model_profile(load_model(p)).name
    ('aligned', 'recipe')
"""
from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import torch

from torchrl_pp.errors import UserError
from torchrl_pp.nets.networks import PickPlaceNets

MODEL_FILE = "model.pt"


@dataclass
class LoadedModel:
    """A loaded model: its nets (eval mode), recipe, run facts, file and default profile (a dict of
    :class:`~torchrl_pp.config.profile.Profile` fields; ``None``: the file carries none,
    :func:`~torchrl_pp.config.profile.model_profile` then derives one from the recipe)."""

    nets: PickPlaceNets
    recipe: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    path: Path | None = None
    profile: dict | None = None


def save_model(path, nets: PickPlaceNets, *, recipe: dict, info: dict | None = None, profile=None) -> Path:
    """Write ``nets`` (config + weights), the recipe, run facts and the default profile to ``path`` atomically.

    Args:
        path: the model file.
        nets: the nets.
        recipe: the resolved recipe (``RecipeConfig.to_dict()``).
        info: facts about the run.
        profile: the model's default profile: a :class:`~torchrl_pp.config.profile.Profile`, a shipped name, a YAML
            file or a dict of fields (checked here); ``None``: none, the recipe's inference fields then act.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    extra = {}
    if profile is not None:
        from torchrl_pp.config.profile import load_profile

        extra["profile"] = load_profile(profile).to_dict()
    torch.save({"format": "torchrl-pp-model/1", **nets.checkpoint(), "recipe": recipe, "info": info or {}, **extra}, tmp)
    tmp.replace(path)  # a kill during the write leaves the previous model intact
    return path


def resolve_model_path(path) -> Path:
    p = Path(path)
    if p.is_dir():
        for cand in (p / MODEL_FILE, p.parent / MODEL_FILE):
            if cand.is_file():
                return cand
        raise UserError(f"no {MODEL_FILE} in '{p}'.", "give a model file, or a run folder whose training saved at least one checkpoint")
    if not p.exists():
        raise UserError(f"checkpoint '{p}' does not exist.", "give a model .pt file or a run folder (e.g. runs/quickstart-...)")
    return p


def load_model(path, *, map_location="cpu") -> LoadedModel:
    """Load a model file, a run folder, a run's checkpoints folder or one of its checkpoints.

    Raises:
        UserError: missing, corrupt or foreign file.
    """
    if Path(path).is_dir() and (Path(path) / "manifest.json").is_file():
        return load_training_checkpoint(path)
    p = resolve_model_path(path)
    try:
        ckpt = torch.load(p, map_location=map_location, weights_only=False)
    except (RuntimeError, pickle.UnpicklingError, zipfile.BadZipFile, EOFError, ValueError, OSError) as e:
        raise UserError(f"checkpoint '{p}' is corrupt or not a torch file ({type(e).__name__}).",
                        "use another checkpoint, or retrain/resume the run that wrote it")
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "config" not in ckpt:
        raise UserError(f"'{p}' is not a torchrl-pp model file.", "give a model.pt written by `torchrl-pp train`")
    try:
        nets = PickPlaceNets.from_checkpoint(ckpt)
    except (RuntimeError, TypeError, KeyError) as e:
        raise UserError(f"'{p}' does not match this version's nets ({str(e).splitlines()[0][:120]}).",
                        "use a model written by this version of torchrl-pp")
    nets.eval()
    return LoadedModel(nets=nets, recipe=ckpt.get("recipe", {}), info=ckpt.get("info", {}), path=p,
                       profile=ckpt.get("profile"))


def load_training_checkpoint(path) -> LoadedModel:
    """The model of one training checkpoint (``RUN/checkpoints/checkpoint-N``), to evaluate any of them.

    Its weights are the served ones: the weight average when the run kept one
    (``train.ema_decay``), else the learner's. The architecture and recipe come from the run's
    ``model.pt``.

    Raises:
        UserError: the folder is not inside a run, or the checkpoint does not load.
    """
    from torchrl.checkpoint import Checkpoint

    from torchrl_pp.nets.weight_average import WeightAverage

    p = Path(path)
    run_model = p.parent.parent / MODEL_FILE
    if not run_model.is_file():
        raise UserError(f"checkpoint '{p}' is not inside a run folder (no {run_model}).",
                        "give RUN/checkpoints/checkpoint-N of a run that `torchrl-pp train` wrote")
    base = load_model(run_model)
    try:
        manifest = Checkpoint.manifest(p)
        if "ema" in manifest["components"]:
            average = WeightAverage(base.nets, decay=0.5)  # the decay does not matter for loading
            Checkpoint(ema=average).load(p, components={"ema"})
            nets, weights = average.module, "weight average"
        else:
            Checkpoint(nets=base.nets).load(p, components={"nets"})
            nets, weights = base.nets, "learner"
    except (RuntimeError, KeyError, OSError, ValueError) as e:
        raise UserError(f"checkpoint '{p}' does not load ({type(e).__name__}: {str(e).splitlines()[0][:120]}).",
                        "use another checkpoint of the run")
    info = {**base.info, "actions": int(manifest["metadata"].get("step", 0)), "from_checkpoint": str(p),
            "weights": weights}
    return LoadedModel(nets=nets.eval(), recipe=base.recipe, info=info, path=p, profile=base.profile)
