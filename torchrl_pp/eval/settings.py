"""The evaluation suite's settings: one frozen object, checked once, that ``torchrl-pp eval`` builds from its
flags and :func:`~torchrl_pp.eval.suite.evaluate_model` runs.

How the models act and what the cell does is the :class:`~torchrl_pp.config.profile.Profile`, not these
settings: they say which experiments run, how often, on which objects and scenes, with which baselines, and
where the report goes.

Examples:
    >>> s = SuiteSettings(experiments=["selection"], counts={"selection": 20}, clutter=False)
    >>> s.experiments, s.episode_counts()["selection"], s.scene_settings
    (('selection',), 20, ('isolation',))
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from torchrl_pp.errors import UserError

if TYPE_CHECKING:
    import argparse
    from collections.abc import Iterable

__all__ = ["SuiteSettings", "BASELINES", "EXPERIMENTS", "FULL_COUNTS", "QUICK_COUNTS", "FULL_OPTIONS", "QUICK_OPTIONS",
           "parse_counts"]

BASELINES = ("separated", "random", "oracle")  # the systems compared with the model's default
EXPERIMENTS = ("placement", "noise_off", "selection", "insertion", "tolerance", "multistep", "sequence")
# Episode counts of the full suite (fits ~30 min on a 2-core CPU with a quickstart-size model) and of --quick.
# Measured (2-core CPU, untrained quickstart-size model, every grasp failing = full step
# budgets): one third of these counts took 139 s, so the full suite takes ~12 min.
FULL_COUNTS = {"placement": 30, "noise_off": 30, "selection": 50, "insertion": 20, "tolerance": 10, "multistep": 10,
               "sequence": 5}
QUICK_COUNTS = {"placement": 1, "noise_off": 1, "selection": 2, "insertion": 1, "tolerance": 1, "multistep": 1,
                "sequence": 1}
# --quick also: clutter capped at 8 objects, 3 objects in the multi-object goal, 2 actions per placement run
# Measured: `torchrl-pp eval --quick` of the quickstart's model took 33-44 s on a 2-core CPU (OMP_NUM_THREADS=2, --threads 1).
QUICK_OPTIONS = {"clutter_cap": 8, "multistep_objects": 3, "budget": 2.0, "attempts": 1}
FULL_OPTIONS = {"clutter_cap": None, "multistep_objects": 6, "budget": 3.0, "attempts": 2}


@dataclass(frozen=True)
class SuiteSettings:
    """What one run of the evaluation suite does (all but the profile): checked when it is made.

    Every bad value is a one-line :class:`~torchrl_pp.errors.UserError` that names the problem and the fix,
    raised here, before a model is loaded or a folder made. The object is frozen and hashable:
    :func:`dataclasses.replace` gives a changed copy, checked again.

    Args:
        experiments: names from :data:`EXPERIMENTS`, run in that order whatever the order given (default: all).
            Stored as a tuple.
        quick: a small version of every experiment (tests, CI): :data:`QUICK_COUNTS` and :data:`QUICK_OPTIONS`.
        episodes: scored placements per system, object set and setting (default, or 0: 30; ``quick``: at most 1).
        counts: per-experiment episode counts over :data:`FULL_COUNTS` / :data:`QUICK_COUNTS`, a mapping or
            ``(name, n)`` pairs, each ``n >= 1``. Stored as pairs in :data:`EXPERIMENTS` order.
        objects: an object set or a mesh folder: the placement and selection experiments run on it alone
            (default: the trained set, screws and unknown; selection on trained and unknown). A folder must hold
            a readable mesh; it is stored as a string.
        seed: evaluation seed (training uses the recipe's small seeds).
        noise: the depth-camera noise model (the noise-off comparison runs anyway).
        clutter: also evaluate placement and insertion in clutter (``None`` reads as ``True``).
        isolation: also in isolation; ``False`` with ``clutter``: the clutter cells alone, on the same scenes as
            in the whole suite. One of the two must be on.
        clutter_cap: at most this many objects (>= 2) in a clutter grasp bin (default: the paper's 25 trained,
            80 screws, 10 unknown; ``quick`` 8).
        baselines: also run the separated, random and oracle systems (``True``), none of them (``False``), or
            those named, e.g. ``("separated",)`` for the Merge NN's gain alone.
        pictures: example pictures saved per experiment and system (>= 0).
        proposal_seed: ``"scene"``: each policy's random draws (the model's proposals, the random baseline's
            actions) are reseeded from every scene's seed, as the env is, so an experiment run alone, or one
            cell, reproduces the whole suite's figures; ``"run"``: one stream per policy runs on through the
            whole evaluation, so each experiment's draws depend on the ones before it.
        threads: torch CPU threads during the evaluation (restored after; ``None`` or 0: leave them). 1 by
            default: the nets are small, and where other jobs share the cores more threads oversubscribe them.
        out_dir: report folder (default: the model's folder ``/eval-<timestamp>``).
        progress: one progress bar per experiment on stderr (``True``, the CLI's default); ``False`` (the
            default here): none; ``None``: tqdm's ``disable=None``, a bar only where stderr is a terminal.

    Examples:
        >>> SuiteSettings(quick=True).episode_counts()["selection"]
        2
        >>> SuiteSettings(quick=True, clutter_cap=3).run_options()["clutter_cap"]
        3
        >>> SuiteSettings(experiments=["dancing"])
        Traceback (most recent call last):
        ...
        torchrl_pp.errors.UserError: unknown experiment(s) ['dancing']. Fix: choose from placement, noise_off, \
selection, insertion, tolerance, multistep, sequence
        >>> SuiteSettings(objects="primitives", seed=7).objects  # doctest: +SKIP
        'primitives'
    """

    experiments: tuple = EXPERIMENTS
    quick: bool = False
    episodes: int | None = None
    counts: tuple = ()
    objects: str | None = None
    seed: int = 10_000
    noise: bool = True
    clutter: bool = True
    isolation: bool = True
    clutter_cap: int | None = None
    baselines: bool | tuple = True
    pictures: int = 1
    proposal_seed: str = "scene"
    threads: int | None = 1
    out_dir: str | Path | None = None
    progress: bool | None = False

    def __post_init__(self):
        experiments = tuple(EXPERIMENTS if self.experiments is None else self.experiments)
        bad = [e for e in experiments if e not in EXPERIMENTS]
        if bad:
            raise UserError(f"unknown experiment(s) {bad}.", f"choose from {', '.join(EXPERIMENTS)}")
        object.__setattr__(self, "experiments", experiments)
        object.__setattr__(self, "counts", _check_counts(self.counts))
        object.__setattr__(self, "clutter", True if self.clutter is None else bool(self.clutter))
        if not isinstance(self.baselines, bool):
            names = tuple(self.baselines)
            bad = [n for n in names if n not in BASELINES]
            if bad:
                raise UserError(f"unknown baseline(s) {bad}.", f"choose from {', '.join(BASELINES)}, or give True / False")
            object.__setattr__(self, "baselines", names)
        if self.proposal_seed not in ("scene", "run"):
            raise UserError(f"proposal_seed {self.proposal_seed!r} is not a choice.", "give 'scene' or 'run'")
        if self.clutter_cap is not None and int(self.clutter_cap) < 2:
            raise UserError(f"--clutter-cap {self.clutter_cap} leaves no clutter.",
                            "give at least 2 objects, or use --no-clutter")
        if not self.scene_settings:
            raise UserError("--no-isolation with --no-clutter leaves no setting to evaluate.", "drop one of them")
        for name, low in (("episodes", 0), ("threads", 0), ("pictures", 0)):
            value = getattr(self, name)
            if value is not None and int(value) < low:
                raise UserError(f"{name} {value} is below {low}.", f"give {name} >= {low} (or leave it out for the default)")
        object.__setattr__(self, "objects", _resolve_objects(self.objects))

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SuiteSettings:
        """The settings of ``torchrl-pp eval``'s parsed flags (after :func:`~torchrl_pp.eval.suite.split_overrides`
        took the profile fields out of ``--only`` and ``--counts``).

        Examples:
            >>> from torchrl_pp.cli.commands import build_parser
            >>> args = build_parser().parse_args(["eval", "m.pt", "--quick", "--only", "selection", "--no-clutter",
            ...                                   "--counts", "selection=3"])
            >>> s = SuiteSettings.from_args(args)
            >>> s.quick, s.experiments, s.counts, s.clutter, s.progress
            (True, ('selection',), (('selection', 3),), False, True)
        """
        return cls(experiments=getattr(args, "only", None) or None, quick=args.quick, episodes=args.episodes,
                   counts=parse_counts(getattr(args, "counts", None)), objects=args.objects, seed=args.seed,
                   noise=not args.no_noise, clutter=not getattr(args, "no_clutter", False),
                   isolation=not getattr(args, "no_isolation", False), clutter_cap=getattr(args, "clutter_cap", None),
                   baselines=not getattr(args, "no_baselines", False), threads=getattr(args, "threads", 1),
                   proposal_seed=getattr(args, "proposal_seed", "scene"), out_dir=args.out,
                   progress=not getattr(args, "no_progress", False))

    @property
    def scene_settings(self) -> tuple:
        """The settings placement and insertion run in: ``"isolation"`` and / or ``"clutter"``."""
        return tuple(s for s, on in (("isolation", self.isolation), ("clutter", self.clutter is not False)) if on)

    def episode_counts(self) -> dict:
        """Each experiment's episode count: the full or quick defaults, ``episodes`` and ``counts`` over them.

        Examples:
            >>> SuiteSettings(episodes=12, counts={"sequence": 2}).episode_counts()
            {'placement': 12, 'noise_off': 30, 'selection': 50, 'insertion': 20, 'tolerance': 10, 'multistep': 10, \
'sequence': 2}
        """
        n = dict(QUICK_COUNTS if self.quick else FULL_COUNTS)
        if self.episodes:
            n["placement"] = int(self.episodes) if not self.quick else min(int(self.episodes), QUICK_COUNTS["placement"])
        n.update(dict(self.counts))
        return n

    def run_options(self) -> dict:
        """The run's sizes beside the counts: ``clutter_cap``, ``multistep_objects``, ``budget`` (actions per
        placement, times the placements) and ``attempts`` (per goal of a sequence)."""
        opt = dict(QUICK_OPTIONS if self.quick else FULL_OPTIONS)
        if self.clutter_cap is not None:
            opt["clutter_cap"] = int(self.clutter_cap)
        return opt

    def replace(self, **changes: Any) -> SuiteSettings:
        """A copy with ``changes`` (field names), checked again.

        Examples:
            >>> SuiteSettings().replace(seed=5, baselines=False).seed
            5
        """
        return dataclasses.replace(self, **changes)


def parse_counts(items: Iterable[str] | None) -> dict[str, int]:
    """``["selection=20", ...]`` -> ``{"selection": 20}``; a one-line UserError on a bad item.

    Examples:
        >>> parse_counts(["selection=20", "insertion=10"])
        {'selection': 20, 'insertion': 10}
    """
    out = {}
    for item in items or []:
        name, _, value = item.partition("=")
        if name not in FULL_COUNTS or not value.isdigit() or int(value) < 1:
            raise UserError(f"--counts item '{item}' is not EXPERIMENT=N.",
                            "use N >= 1 and one of: " + ", ".join(FULL_COUNTS))
        out[name] = int(value)
    return out


def _check_counts(counts) -> tuple:
    """``counts`` (a mapping or pairs) as ``(name, n)`` pairs in :data:`EXPERIMENTS` order; a one-line UserError
    for an unknown name or a count below 1."""
    given = dict(counts.items() if hasattr(counts, "items") else (counts or ()))
    for name, value in given.items():
        if name not in FULL_COUNTS:
            raise UserError(f"counts names {name!r}, which is no experiment.", "use one of: " + ", ".join(FULL_COUNTS))
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise UserError(f"counts {name}={value!r} is not a count.", f"give {name} a whole number >= 1")
    return tuple((name, given[name]) for name in FULL_COUNTS if name in given)


def _resolve_objects(objects):
    """A set name or an existing mesh folder; a one-line UserError otherwise (the simulator's object sets are
    imported only when ``objects`` is given)."""
    if objects is None:
        return None
    from torchrl_pp.envs.objects import OBJECT_SETS

    if objects in OBJECT_SETS:
        return objects
    p = Path(objects)
    if not p.is_dir():
        raise UserError(f"--objects '{objects}' is neither an object set ({', '.join(OBJECT_SETS)}) nor a folder.",
                        "give a set name or an existing folder of .obj/.stl/.glb/.gltf/.ply meshes")
    try:
        from torchrl_pp.envs.objects import make_object_set

        make_object_set(str(p))
    except ValueError as e:
        raise UserError(f"--objects: {e}.", "put at least one readable mesh file in the folder") from None
    return str(p)
