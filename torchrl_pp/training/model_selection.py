"""Keep a run's best model by a held-out placement error, measured at every checkpoint.

The error is the one a real cell can measure (``checkpoint.select_measure=image``, the default):
the placed object's offset between the place result's heightmap and the demonstrated goal's
(:mod:`torchrl_pp.placement_error`), not the simulator's object poses (``truth``). Both are logged.

Measured on the ``paper`` runs: the placement error in isolation swings from one checkpoint to
the next (6.6 mm at 4,500 actions, 12.0 mm 100 actions earlier; 46.6 mm after 2,000 more), so
the last checkpoint is a poor choice of model. The authors selected by a validation split;
here the validation is the task itself: a few placements in isolation, one object of each
type in turn, on seeds disjoint from training (small seeds) and from ``torchrl-pp eval``
(10,000 and up).

The offline phase has its own selector (``checkpoint.offline_select_every``): its candidates
are its own checkpoints, kept apart from the collection's (:data:`BEST_OFFLINE_MODEL_FILE`,
``offline_selection.jsonl``), because the phase's start is the collection's best and the
phase is there for what these scenes do not score (which object is in the hand). Measured on
the ``paper_fullbin`` run continued offline: 4.0, 4.8 and 4.1 mm over 81 isolation placements
at 2,000, 3,000 and 4,000 steps, so its last step is no surer a choice than the collection's.

Examples:
    >>> sel = BestModelSelector(cfg, run_dir, placements=9)  # doctest: +SKIP
    >>> sel(nets, step=500)  # doctest: +SKIP
    7.4
"""
from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import torch

#: The selected model, in the run folder.
BEST_MODEL_FILE = "best_model.pt"

#: The offline phase's selected model, in the run folder.
BEST_OFFLINE_MODEL_FILE = "best_offline_model.pt"

#: First seed of the selection scenes (training uses small seeds, ``eval`` 10,000 and up).
SELECTION_SEED = 50_000


class BestModelSelector:
    """Scores the nets on held-out isolation placements and writes the best to ``best_model.pt``.

    Args:
        cfg: the run's :class:`~torchrl_pp.config.recipe.RecipeConfig` (object set, noise, inference sizes).
        run_dir: the run folder; the log file there holds every score (a resumed run
            reads its best so far back from it).
        placements: scored placements per checkpoint (one object type after the other).
        seed: first scene seed.
        model_file, log_file: where the best model and the scores go, in ``run_dir``.
        step_key: what a step counts, the name it has in the log (``actions`` while
            collecting, ``offline_updates`` in the offline phase).
        measure: ``"image"`` (the image-based placement error) or ``"truth"``; defaults to the
            recipe's ``checkpoint.select_measure``.
    """

    def __init__(self, cfg, run_dir, *, placements: int, seed: int = SELECTION_SEED,
                 model_file: str = BEST_MODEL_FILE, log_file: str = "selection.jsonl", step_key: str = "actions",
                 measure: str | None = None):
        self.cfg, self.placements, self.seed = cfg, int(placements), int(seed)
        self.measure = getattr(cfg.checkpoint, "select_measure", "image") if measure is None else measure
        if self.measure not in ("image", "truth"):
            raise ValueError(f"checkpoint.select_measure must be image or truth, got {self.measure!r}")
        self.path = Path(run_dir) / model_file
        self.log = Path(run_dir) / log_file
        self.step_key = step_key
        self.env = None
        self.best = math.inf
        self.scored: set[int] = set()  # steps already scored
        if self.log.exists():  # a resumed run
            lines = [json.loads(x) for x in self.log.read_text().splitlines() if x.strip()]
            self.scored = {int(x[step_key]) for x in lines}
            if self.path.exists():
                key = self._log_key
                self.best = min((x[key] for x in lines if x.get(key) is not None), default=math.inf)

    @property
    def _log_key(self) -> str:
        return "image_translation_mm" if self.measure == "image" else "translation_mm"

    def score(self, nets) -> dict:
        """Placement stats of ``nets`` (the default system, greedy) on the selection scenes."""
        from torchrl_pp.envs import PickPlaceEnv
        from torchrl_pp.eval.placement import placement_experiment
        from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions

        cfg = self.cfg
        if self.env is None:  # one env for the run: a new one costs seconds (renderer start)
            self.env = PickPlaceEnv(object_set=cfg.env.object_set, num_objects=1, goal_mode="random",
                                    noise=cfg.env.noise, rgb=cfg.env.rgb, seed=self.seed,
                                    fine_images=cfg.policy.align_fine if cfg.policy.align_place else 1)
        policy = PickPlacePolicy(copy.deepcopy(nets).eval(), options=PolicyOptions.from_recipe(cfg.policy, selection="greedy"),
                                 generator=torch.Generator().manual_seed(self.seed))
        types = list(range(len(self.env.catalogue)))
        return placement_experiment(self.env, policy, episodes=self.placements, max_steps=3 * self.placements,
                                    types=types, seed=self.seed)

    def __call__(self, nets, *, step: int, info: dict | None = None) -> float:
        """Score ``nets`` at ``step``; if they beat the best so far, write them to the model file
        (with ``info`` beside the score in its info).

        Returns the mean translation error (``inf`` when no placement scored).
        """
        r = self.score(nets)
        self.scored.add(int(step))
        t = r["image_translation_mm" if self.measure == "image" else "translation_mm"]
        mm = t["mean"] if t["n"] else math.inf
        truth, image = r["translation_mm"], r["image_translation_mm"]
        better = mm < self.best
        if better:
            from torchrl_pp.nets.model_io import save_model

            self.best = mm
            save_model(self.path, nets, recipe=self.cfg.to_dict(),
                       info={**(info or {}), self.step_key: step, "selection_translation_mm": mm,
                             "selection_measure": self.measure, "selection_n": t["n"]})
        with open(self.log, "a") as f:
            f.write(json.dumps({self.step_key: step, "measure": self.measure,
                                "translation_mm": truth["mean"] if truth["n"] else None,
                                "rotation_deg": r["rotation_deg"]["mean"] if truth["n"] else None,
                                "image_translation_mm": image["mean"] if image["n"] else None,
                                "image_rotation_deg": r["image_rotation_deg"]["mean"] if image["n"] else None,
                                "n": t["n"], "best": better}) + "\n")
        return mm

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
