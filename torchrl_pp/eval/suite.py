"""``torchrl-pp eval``: the paper's experiments (§IV) in simulation, beside its real-robot numbers.

Experiments (one module each under :mod:`torchrl_pp.eval`):

* **placement error** (§IV-B, Fig. 5): trained objects, screws and unknown objects, in
  isolation and in clutter (25 / 80 / 10 objects; only places of the goal's type count),
  measured from ground truth and from the images; the grasp rate in clutter comes with it;
  once more with the depth noise off, to show its effect.
* **selection** (§IV-D, Fig. 7): grasp the one of five distinct objects the goal shows, on the
  trained and the unknown set; against template matching, random actions and chance (20 %).
* **insertion** (§IV-C, Table I): the five shapes into a peg board at 1 mm clearance, isolation
  and clutter.
* **tolerance** (ours): the same isolation insertions by the oracle with its place moved by
  0.5–3 mm or turned by 1–8°: the precision the holes ask for.
* **multiple steps** (§IV-E, Fig. 8): one goal with six objects; a sequence of goal images.

Compared systems: the model (``default``: N proposals, greedy), the **separated** system
(N = 1), **random** actions and the ground-truth **oracle** (an upper bound). Every figure
carries n, mean and standard error; the seeds (default 10000 and up) are disjoint from
training's small seeds.

How the models act and what the cell does is one :class:`~torchrl_pp.config.profile.Profile`: the model's own
(``models/general.pt`` carries ``full``), or ``profile="paper"`` (the paper's cell), ``"aligned"``, ``"full"``
or a YAML file, with dotted overrides (``profile.goal_prior_mm=25``). The report records it, resolved.
What the suite runs (experiments, counts, objects, seed, noise, isolation / clutter, baselines, threads, report
folder, progress bars) is one frozen :class:`~torchrl_pp.eval.settings.SuiteSettings`, checked when it is made;
``torchrl-pp eval`` builds it from its flags (:meth:`SuiteSettings.from_args`).

Outputs in ``out_dir``: ``report.json`` (every number), ``report.md`` (tables with the
paper's figures beside ours), ``placement_error.png`` (Fig. 5), ``selection.png`` (Fig. 7),
``pictures/`` (example heatmaps and before / goal / result strips). With a TorchRL logger,
every number also goes to ``logger.log_scalar`` under ``eval/...``.

Progress: with ``SuiteSettings(progress=True)`` (``torchrl-pp eval``'s default; ``--no-progress`` turns it off) every
experiment shows one tqdm bar on stderr, labelled with its name, counting its placements, trials, tries
or episodes, with the rate and an ETA. Called from Python the evaluation is quiet unless asked
(``progress=False``, as a training's final evaluation runs); ``progress=None`` follows tqdm's
``disable=None``: a bar only where stderr is a terminal. The bars draw no random numbers and change no result.

Examples:
    >>> settings = SuiteSettings(quick=True, out_dir="eval-quick")
    >>> report = evaluate_model("runs/quickstart-.../model.pt", None, settings)  # doctest: +SKIP
    >>> sorted(report["results"])[:3]  # doctest: +SKIP
    ['counts', 'insertion', 'model']
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from torchrl_pp.config.profile import Profile, load_profile, model_profile
from torchrl_pp.errors import UserError
from torchrl_pp.eval.common import PictureRecorder, bar_safe_log, log_results, make_systems, progress_bar
from torchrl_pp.eval.insertion import insertion_count, insertion_experiment, insertion_tolerance, tolerance_count
from torchrl_pp.eval.multistep import multistep_experiment, sequence_experiment
from torchrl_pp.eval.placement import CLUTTER_OBJECTS, placement_experiment, run_placement  # noqa: F401
from torchrl_pp.eval.report import PAPER_PLACEMENT, placement_chart, report_markdown, selection_chart  # noqa: F401
from torchrl_pp.eval.selection import selection_experiment
from torchrl_pp.eval.settings import (  # noqa: F401
    EXPERIMENTS,
    FULL_COUNTS,
    FULL_OPTIONS,
    QUICK_COUNTS,
    QUICK_OPTIONS,
    SuiteSettings,
    parse_counts,
)
from torchrl_pp.nets.model_io import load_model

if TYPE_CHECKING:
    import argparse
    from collections.abc import Callable, Sequence

    from torchrl.record.loggers import Logger

    from torchrl_pp.nets.model_io import LoadedModel

__all__ = ["evaluate_model", "evaluate_cli", "resolve_profile", "SuiteSettings", "EXPERIMENTS", "FULL_COUNTS",
           "QUICK_COUNTS", "placement_experiment", "make_systems", "report_markdown", "next_steps"]


def evaluate_model(model_path: Path | str, profile: str | Profile | dict | None = None,
                   settings: SuiteSettings | None = None, *, overrides: Sequence[str] = (),
                   logger: Logger | None = None, log: Callable[..., Any] | None = print, **options: Any) -> dict:
    """Run the evaluation suite on a model and write the report.

    How the models act (the proposals, the re-ranking, the place alignment, the goal prior, the avoided grasps,
    the look under the hand, the guarded place, the set-backs, the insertion's retries) is one
    :class:`~torchrl_pp.config.profile.Profile`: the model's own (:func:`~torchrl_pp.config.profile.model_profile`) unless
    ``profile`` names another, with ``overrides`` on top. It configures the model systems (``default`` and
    ``separated``) and the cell every system acts in; the report records it, resolved against the model.
    What the suite runs (experiments, counts, objects, seed, noise, settings, baselines, threads, report folder,
    progress bars) is one :class:`~torchrl_pp.eval.settings.SuiteSettings`.

    Args:
        model_path: a ``model.pt``, a run folder or its ``checkpoints/`` folder.
        profile: ``"paper"``, ``"aligned"``, ``"full"``, a YAML file of profile fields, a dict or a
            :class:`~torchrl_pp.config.profile.Profile` (default: the model's own).
        settings: the suite's :class:`~torchrl_pp.eval.settings.SuiteSettings` (default: ``SuiteSettings()``,
            the whole suite, quiet).
        overrides: dotted ``profile.FIELD=VALUE`` strings on top of the profile, e.g. ``["profile.goal_prior_mm=25"]``.
        logger: a TorchRL logger; every number goes to ``log_scalar("eval/...", value, step=0)``.
        log: printer of each experiment's start and each cell's figures (``None``: silent). With progress bars
            on, its lines print above them.
        **options: :class:`~torchrl_pp.eval.settings.SuiteSettings` fields over ``settings`` (``quick=True``,
            ``experiments=["selection"]``, ...), checked as the object checks them.

    Returns:
        ``{"results": dict, "markdown": str, "out_dir": str}``; ``results["profile"]`` is the resolved profile.

    Raises:
        UserError: a bad setting (see :class:`~torchrl_pp.eval.settings.SuiteSettings`), a missing model, a bad
            profile.

    Examples:
        >>> settings = SuiteSettings(experiments=["selection"], counts={"selection": 20}, progress=True)
        >>> report = evaluate_model("runs/quickstart-x", None, settings)  # doctest: +SKIP
        >>> evaluate_model("models/general.pt", "paper", SuiteSettings(quick=True),
        ...                overrides=["profile.align_place=true"])  # doctest: +SKIP
        >>> evaluate_model("models/general.pt", quick=True, out_dir="eval-quick")  # doctest: +SKIP
    """
    import torch

    settings = settings or SuiteSettings()
    if options:
        settings = settings.replace(**options)
    log = log or (lambda *a, **k: None)
    old_threads = torch.get_num_threads()
    if settings.threads:
        torch.set_num_threads(int(settings.threads))
    try:
        loaded = load_model(model_path)
        prof = resolve_profile(loaded, profile, overrides)
        return _evaluate(loaded, prof, settings, logger=logger,
                         log=bar_safe_log(log) if settings.progress is not False else log)
    finally:
        torch.set_num_threads(old_threads)


def resolve_profile(loaded: LoadedModel, profile: str | Profile | dict | None = None,
                    overrides: Sequence[str] = ()) -> Profile:
    """The profile an evaluation or an inference of ``loaded`` (:class:`~torchrl_pp.nets.model_io.LoadedModel`) acts
    with: ``profile`` (default: the model's own) with ``overrides``, resolved against the model's recipe.

    Examples:
        >>> from torchrl_pp.nets.model_io import LoadedModel
        >>> from torchrl_pp.nets import NetConfig, PickPlaceNets
        >>> m = LoadedModel(PickPlaceNets(NetConfig(width=0.25)), recipe={"policy": {"proposals": 8}})
        >>> p = resolve_profile(m, "aligned", ["profile.goal_prior_mm=20"])
        >>> p.name, p.proposals, p.align_candidates, p.goal_prior_mm
        ('aligned', 8, 8, 20.0)
    """
    chosen = load_profile(profile, overrides, default=model_profile(loaded))
    return chosen.resolve(loaded.recipe, window_match=getattr(loaded.nets, "match", None) is not None)


@dataclass
class _Suite:
    """One evaluation's shared state, made by :func:`_prepare`: what every experiment step reads."""

    loaded: object
    prof: Profile
    cfg: SuiteSettings
    log: object
    trained: str
    rgb: bool
    rotations: int
    n: dict  # episode counts
    opt: dict  # run_options()
    out_dir: Path
    systems: list
    record: PictureRecorder
    place_sets: list
    select_sets: list
    env: object = None
    models: list = field(default_factory=list)  # the systems that can insert and follow goals

    @property
    def cells(self) -> tuple:
        return self.cfg.scene_settings


def _evaluate(loaded, prof: Profile, settings: SuiteSettings, *, logger, log) -> dict:
    """The suite on ``loaded`` acting with ``prof`` (resolved), as ``settings`` say: the experiments, then the
    report's files. ``log`` is called as given (:func:`evaluate_model` makes it bar-safe)."""
    suite = _prepare(loaded, prof, settings, log)
    results = _results_header(suite)
    t_all = time.time()
    suite.env = _make_env(suite)
    try:
        _run_experiments(suite, results)
    finally:
        suite.env.close()
    results["wall_time_s"] = round(time.time() - t_all, 1)
    md = _write_report(suite, results, logger)
    return {"results": results, "markdown": md, "out_dir": str(suite.out_dir)}


def _prepare(loaded, prof: Profile, cfg: SuiteSettings, log) -> _Suite:
    """The recipe's facts, the counts, the report folder (made here), the compared systems and object sets."""
    recipe = loaded.recipe or {}
    policy_cfg, env_cfg = recipe.get("policy", {}), recipe.get("env", {})
    trained = env_cfg.get("object_set", "primitives")
    rotations = int(policy_cfg.get("rotations", 37))
    out_dir = Path(cfg.out_dir) if cfg.out_dir else loaded.path.parent / f"eval-{datetime.now():%Y%m%d-%H%M%S}"
    out_dir.mkdir(parents=True, exist_ok=True)
    systems = make_systems(loaded.nets, rotations=rotations, proposals=prof.proposals, seed=cfg.seed,
                           baselines=cfg.baselines, scene_seeded=cfg.proposal_seed == "scene", **_system_kwargs(prof))
    suite = _Suite(loaded=loaded, prof=prof, cfg=cfg, log=log, trained=trained, rgb=bool(env_cfg.get("rgb", False)),
                   rotations=rotations, n=cfg.episode_counts(), opt=cfg.run_options(), out_dir=out_dir,
                   systems=systems, record=PictureRecorder(out_dir, per_tag=cfg.pictures),
                   place_sets=[cfg.objects] if cfg.objects else list(dict.fromkeys([trained, "screws", "unknown"])),
                   select_sets=[cfg.objects] if cfg.objects else list(dict.fromkeys([trained, "unknown"])))
    suite.models = [s for s in systems if s.name in ("default", "separated", "oracle")]
    return suite


def _results_header(s: _Suite) -> dict:
    """``report.json``'s first keys: the model, the profile (resolved, and under its flat keys), the settings."""
    cfg, prof = s.cfg, s.prof
    results = {"model": str(s.loaded.path), "trained_objects": s.trained, "noise": cfg.noise, "quick": cfg.quick,
               "seed": cfg.seed, "rotations": s.rotations, "proposals": prof.proposals, "profile": prof.to_dict(),
               **_profile_keys(prof), "proposal_seed": cfg.proposal_seed, "counts": s.n, "episodes": s.n["placement"],
               "experiments": list(cfg.experiments), "settings": list(s.cells), "options": dict(s.opt), "timing_s": {}}
    if not _shipped(s.loaded.path):
        results["next"] = next_steps()
    return results


def _make_env(s: _Suite):
    """The one env every experiment reconfigures (:func:`~torchrl_pp.eval.common.scene_env`), in the profile's cell."""
    from torchrl_pp.envs import PickPlaceEnv

    return PickPlaceEnv(object_set=s.trained, num_objects=1, goal_mode="random", noise=s.cfg.noise, rgb=s.rgb,
                        seed=s.cfg.seed, **s.prof.env_kwargs())


def _run_experiments(s: _Suite, results: dict) -> None:
    """Every chosen experiment, in :data:`EXPERIMENTS` order, under its progress bar and timed, into ``results``."""
    for name in EXPERIMENTS:
        if name not in s.cfg.experiments:
            continue
        run, total, unit = _STEPS[name]
        t0 = time.time()
        s.log(f"eval: {name} ...")
        with progress_bar(name, total(s), unit=unit, enabled=s.cfg.progress) as bar:
            results[name] = run(s, bar)
        results["timing_s"][name] = round(time.time() - t0, 1)
    if s.cfg.noise is False and "noise_off" in results:  # the comparison run had the noise on: name it so
        results["noise_on"] = results.pop("noise_off")


def _placement(s: _Suite, bar) -> dict:
    return run_placement(s.systems, object_sets=s.place_sets, settings=s.cells, episodes=s.n["placement"],
                         seed=s.cfg.seed, noise=s.cfg.noise, rgb=s.rgb, record=s.record, log=s.log,
                         budget=s.opt["budget"], clutter_cap=s.opt["clutter_cap"], env=s.env, progress=bar)


def _noise_off(s: _Suite, bar) -> dict:
    return run_placement([s.systems[0]], object_sets=[s.place_sets[0]], settings=("isolation",),
                         episodes=s.n["noise_off"], seed=s.cfg.seed, noise=not s.cfg.noise, rgb=s.rgb, log=s.log,
                         budget=s.opt["budget"], env=s.env, progress=bar)


def _selection(s: _Suite, bar) -> dict:
    return {str(o): selection_experiment(s.systems, object_set=o, trials=s.n["selection"],
                                         seed=s.cfg.seed + 10_000 + 1000 * i, noise=s.cfg.noise, rgb=s.rgb,
                                         record=s.record, log=s.log, env=s.env, progress=bar)
            for i, o in enumerate(s.select_sets)}


def _insertion(s: _Suite, bar) -> dict:
    return insertion_experiment(s.models, tries=s.n["insertion"], seed=s.cfg.seed + 20_000, noise=s.cfg.noise,
                                rgb=s.rgb, settings=s.cells, record=s.record, log=s.log,
                                clutter_cap=s.opt["clutter_cap"], grasp_retries=s.prof.grasp_retries, env=s.env,
                                progress=bar)


def _tolerance_grid(s: _Suite) -> dict:
    """The oracle's place perturbations (quick: two; otherwise the experiment's defaults)."""
    return {"shifts_mm": (0.0, 3.0), "turns_deg": ()} if s.cfg.quick else {}


def _tolerance(s: _Suite, bar) -> dict:  # the oracle's place perturbed: what the holes ask
    return insertion_tolerance(tries=s.n["tolerance"], seed=s.cfg.seed + 20_000, noise=s.cfg.noise, log=s.log,
                               env=s.env, progress=bar, **_tolerance_grid(s))


def _multistep(s: _Suite, bar) -> dict:
    return multistep_experiment(s.models, object_set=s.trained, episodes=s.n["multistep"], seed=s.cfg.seed + 30_000,
                                noise=s.cfg.noise, rgb=s.rgb, record=s.record, log=s.log,
                                n_objects=s.opt["multistep_objects"], env=s.env, progress=bar)


def _sequence(s: _Suite, bar) -> dict:
    return sequence_experiment(s.models, object_set=s.trained, episodes=s.n["sequence"], seed=s.cfg.seed + 40_000,
                               noise=s.cfg.noise, rgb=s.rgb, record=s.record, log=s.log, attempts=s.opt["attempts"],
                               env=s.env, progress=bar)


# Each experiment: its step, the total its progress bar counts to, and what one count is.
_STEPS = {
    "placement": (_placement, lambda s: len(s.systems) * len(s.place_sets) * len(s.cells) * s.n["placement"],
                  "placement"),
    "noise_off": (_noise_off, lambda s: s.n["noise_off"], "placement"),
    "selection": (_selection, lambda s: len(s.select_sets) * len(s.systems) * s.n["selection"], "trial"),
    "insertion": (_insertion, lambda s: insertion_count(len(s.models), tries=s.n["insertion"], settings=s.cells), "try"),
    "tolerance": (_tolerance, lambda s: tolerance_count(tries=s.n["tolerance"], **_tolerance_grid(s)), "try"),
    "multistep": (_multistep, lambda s: len(s.models) * s.n["multistep"], "episode"),
    "sequence": (_sequence, lambda s: len(s.models) * s.n["sequence"], "episode"),
}


def _write_report(s: _Suite, results: dict, logger) -> str:
    """``report.md``, ``report.json``, the charts (with their cells) and the logger's scalars; the Markdown."""
    out_dir = s.out_dir
    md = report_markdown(results)
    if results.get("placement"):
        placement_chart(results["placement"], out_dir / "placement_error.png")
    if results.get("selection"):
        selection_chart(results["selection"], out_dir / "selection.png")
    results["pictures"] = [str(Path(f).relative_to(out_dir)) for f in s.record.files]
    (out_dir / "report.md").write_text(md)
    (out_dir / "report.json").write_text(json.dumps(results, indent=2, default=str))
    log_results(logger, {k: v for k, v in results.items() if k not in ("counts", "seed", "rotations", "proposals")})
    return md


def split_overrides(args) -> list:
    """The CLI's profile overrides: its positional ``key=value`` words, and those that ``--only`` or ``--counts``
    swallowed (``--only placement profile.align_place=true``), taken out of those lists.

    Examples:
        >>> from types import SimpleNamespace
        >>> a = SimpleNamespace(overrides=["goal_prior_mm=25"], only=["placement", "profile.align_place=true"],
        ...                     counts=["selection=20"])
        >>> split_overrides(a), a.only, a.counts
        (['goal_prior_mm=25', 'profile.align_place=true'], ['placement'], ['selection=20'])
    """
    import dataclasses

    fields = {f.name for f in dataclasses.fields(Profile)}
    out = list(getattr(args, "overrides", None) or [])
    for name in ("only", "counts"):
        items = getattr(args, name, None)
        if not items:
            continue
        keep = []
        for item in items:
            key = item.split("=", 1)[0]
            if "=" in item and (name == "only" or key.startswith("profile.") or (key in fields and key not in FULL_COUNTS)):
                out.append(item)
            else:
                keep.append(item)
        setattr(args, name, keep)
    return out


def evaluate_cli(args: argparse.Namespace) -> None:
    """``torchrl-pp eval CHECKPOINT [--profile NAME|FILE] [profile.FIELD=VALUE ...] [--quick] [--only EXP ...] ...``.

    The model's own profile unless ``--profile``; a progress bar per experiment on stderr unless ``--no-progress``.
    The flags become one :class:`~torchrl_pp.eval.settings.SuiteSettings` (:meth:`~SuiteSettings.from_args`),
    checked before the model loads.

    Args:
        args: ``torchrl-pp eval``'s parsed arguments (:func:`~torchrl_pp.cli.commands.build_parser`).

    Examples:
        >>> from torchrl_pp.cli.commands import build_parser
        >>> evaluate_cli(build_parser().parse_args(["eval", "models/general.pt", "--quick"]))  # doctest: +SKIP
    """
    overrides = split_overrides(args)
    settings = SuiteSettings.from_args(args)
    report = evaluate_model(args.checkpoint, getattr(args, "profile", None), settings, overrides=overrides)
    print(report["markdown"])
    print(f"report: {report['out_dir']}/report.md")


def _system_kwargs(prof: Profile) -> dict:
    """The profile's inference options as :func:`~torchrl_pp.eval.common.make_systems` keywords (metres), those at
    the policy's defaults left out."""
    kw = prof.policy_kwargs()
    kw.pop("num_proposals", None)
    defaults = {"selection": "greedy", "align_turn_deg": 180.0, "goal_prior_matches": 3}
    return {k: v for k, v in kw.items() if k not in defaults or v != defaults[k]}


def _profile_keys(prof: Profile) -> dict:
    """The resolved profile's options under the report's flat keys (``report.json`` readers and the report's header)."""
    return {"place_rotations": prof.place_rotations, "rerank_top": prof.rerank_top,
            "rerank_merge_weight": prof.rerank_merge_weight, "align_place": prof.align_place,
            "align_fine": prof.align_fine if prof.align_place else None,
            "align_candidates": prof.align_candidates if prof.align_place else None,
            "avoid_failed_grasp_mm": prof.avoid_failed_grasp_mm, "avoid_memory": prof.avoid_memory,
            "goal_prior_mm": prof.goal_prior_mm, "in_hand_look": prof.in_hand_look,
            "in_hand_fine": prof.align_fine if prof.in_hand_look else None, "place_search_mm": prof.place_search_mm,
            "reject_mismatch": prof.reject_mismatch_pct / 100, "reject_height_mm": prof.reject_height_mm,
            "grasp_retries": prof.grasp_retries}


def _shipped(path) -> bool:
    """Whether ``path`` is one of the shipped models (``models/manifest.yaml``)."""
    from torchrl_pp.nets.model_manifest import shipped_paths

    try:
        return Path(path).resolve() in shipped_paths()
    except UserError:
        return False


def next_steps() -> str:
    """The report's last paragraph for a model that is not a shipped one: which model and profile to use next.

    Examples:
        >>> "models/general.pt" in next_steps()
        True
    """
    from torchrl_pp.nets.model_manifest import load_manifest

    try:
        models = load_manifest()
    except UserError:
        return ""
    uses = "; ".join(f"`models/{m['file']}` (profile `{m['profile']}`): {m['use']}" for m in models)
    first = models[0]["file"] if models else "general.pt"
    return (f"Next: a shipped model (`torchrl-pp models`), each with the profile it acts with by default: {uses}. "
            f"`torchrl-pp eval models/{first} --only placement` measures one; `--profile paper` gives the paper's cell.")
