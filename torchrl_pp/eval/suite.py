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

Outputs in ``out_dir``: ``report.json`` (every number), ``report.md`` (tables with the
paper's figures beside ours), ``placement_error.png`` (Fig. 5), ``selection.png`` (Fig. 7),
``pictures/`` (example heatmaps and before / goal / result strips). With a TorchRL logger,
every number also goes to ``logger.log_scalar`` under ``eval/...``.

Progress: with ``progress=True`` (``torchrl-pp eval``'s default; ``--no-progress`` turns it off) every
experiment shows one tqdm bar on stderr, labelled with its name, counting its placements, trials, tries
or episodes, with the rate and an ETA. Called from Python the evaluation is quiet unless asked
(``progress=False``, as a training's final evaluation runs); ``progress=None`` follows tqdm's
``disable=None``: a bar only where stderr is a terminal. The bars draw no random numbers and change no result.

Examples:
    >>> report = evaluate_model("runs/quickstart-.../model.pt", quick=True, out_dir="eval-quick")  # doctest: +SKIP
    >>> sorted(report["results"])[:3]  # doctest: +SKIP
    ['counts', 'insertion', 'model']
"""
from __future__ import annotations

import json
import time
from datetime import datetime
from pathlib import Path

from torchrl_pp.config.profile import Profile, load_profile, model_profile
from torchrl_pp.errors import UserError
from torchrl_pp.eval.common import PictureRecorder, bar_safe_log, log_results, make_systems, progress_bar
from torchrl_pp.eval.placement import CLUTTER_OBJECTS, placement_experiment  # noqa: F401
from torchrl_pp.eval.report import PAPER_PLACEMENT, placement_chart, report_markdown, selection_chart  # noqa: F401
from torchrl_pp.nets.model_io import load_model

__all__ = ["evaluate_model", "evaluate_cli", "resolve_profile", "EXPERIMENTS", "FULL_COUNTS", "QUICK_COUNTS",
           "placement_experiment", "make_systems", "report_markdown", "next_steps"]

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


def _resolve_objects(objects):
    """A set name or an existing mesh folder; a one-line UserError otherwise."""
    from torchrl_pp.envs.objects import OBJECT_SETS

    if objects is None or objects in OBJECT_SETS:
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


def evaluate_model(model_path, *, profile=None, overrides=(), episodes: int | None = None, baselines: bool = True,
                   out_dir=None, logger=None, quick: bool = False, objects: str | None = None, seed: int = 10_000,
                   noise: bool = True, clutter: bool | None = None, isolation: bool = True, clutter_cap: int | None = None,
                   experiments=None, counts: dict | None = None, pictures: int = 1, threads: int | None = 1,
                   proposal_seed: str = "scene", log=print, progress: bool | None = False) -> dict:
    """Run the evaluation suite on a model and write the report.

    How the models act (the proposals, the re-ranking, the place alignment, the goal prior, the avoided grasps,
    the look under the hand, the guarded place, the set-backs, the insertion's retries) is one
    :class:`~torchrl_pp.config.profile.Profile`: the model's own (:func:`~torchrl_pp.config.profile.model_profile`) unless
    ``profile`` names another, with ``overrides`` on top. It configures the model systems (``default`` and
    ``separated``) and the cell every system acts in; the report records it, resolved against the model.

    Args:
        model_path: a ``model.pt``, a run folder or its ``checkpoints/`` folder.
        profile: ``"paper"``, ``"aligned"``, ``"full"``, a YAML file of profile fields, a dict or a
            :class:`~torchrl_pp.config.profile.Profile` (default: the model's own).
        overrides: dotted ``profile.FIELD=VALUE`` strings on top of it, e.g. ``["profile.goal_prior_mm=25"]``.
        episodes: scored placements per system, object set and setting (default: 30, quick 1).
        baselines: also run the separated, random and oracle systems.
        out_dir: report folder (default: the model's folder ``/eval-<timestamp>``).
        logger: a TorchRL logger; every number goes to ``log_scalar("eval/...", value, step=0)``.
        quick: a small version of every experiment (tests, CI).
        objects: an object set or a mesh folder: the placement and selection experiments run on it
            alone (default: the trained set, screws and unknown; selection on trained and unknown).
        seed: evaluation seed (training uses the recipe's small seeds).
        noise: the depth-camera noise model (the noise-off comparison runs anyway).
        clutter: also evaluate placement and insertion in clutter (default True).
        isolation: also in isolation (default True); ``False`` with ``clutter``: the clutter cells
            alone, on the same scenes as in the whole suite.
        clutter_cap: at most this many objects in a clutter grasp bin (default: the paper's 25
            trained, 80 screws, 10 unknown; ``quick`` 8). The ``paper`` recipe trains with at most 6.
        experiments: names from :data:`EXPERIMENTS` (default all).
        counts: per-experiment episode counts overriding :data:`FULL_COUNTS` / :data:`QUICK_COUNTS`.
        pictures: example pictures saved per experiment and system.
        proposal_seed: ``"scene"``: each policy's random draws (the model's proposals, the random
            baseline's actions) are reseeded from every scene's seed, as the env is, so an experiment
            run alone (``experiments``), or one cell, reproduces the whole suite's figures and systems
            and settings are compared on the same draws; ``"run"``: one stream per policy runs on
            through the whole evaluation, so each experiment's draws depend on the ones before it.
        threads: torch CPU threads during the evaluation (restored after). 1 by default: the
            nets are small, and where other jobs share the cores more threads oversubscribe them:
            measured 0.35 s per action with 1 thread against 1.5-8 s with 2.
        log: printer of each experiment's start and each cell's figures (``None``: silent).
        progress: one progress bar per experiment on stderr, labelled with its name: the placements, trials,
            tries or episodes done of all, the rate and an ETA (``True``; the CLI's default). ``False`` (the
            default here): none. ``None``: tqdm's ``disable=None``, a bar only where stderr is a terminal.
            With bars on, ``log``'s lines print above them. The bars change no result and no random stream.

    Returns:
        ``{"results": dict, "markdown": str, "out_dir": str}``; ``results["profile"]`` is the resolved profile.

    Raises:
        UserError: missing model, missing or empty ``objects`` folder, unknown experiment, a bad profile.

    Examples:
        >>> evaluate_model("runs/quickstart-x", experiments=["selection"], counts={"selection": 20})  # doctest: +SKIP
        >>> evaluate_model("models/general.pt", profile="paper", overrides=["profile.align_place=true"])  # doctest: +SKIP
    """
    import torch

    log = log or (lambda *a, **k: None)
    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        return _evaluate(model_path, profile=profile, overrides=overrides, episodes=episodes, baselines=baselines,
                         out_dir=out_dir, logger=logger, quick=quick, objects=objects, seed=seed, noise=noise,
                         clutter=clutter, isolation=isolation, clutter_cap=clutter_cap, experiments=experiments,
                         counts=counts, pictures=pictures, proposal_seed=proposal_seed,
                         log=bar_safe_log(log) if progress is not False else log, progress=progress)
    finally:
        torch.set_num_threads(old_threads)


def resolve_profile(loaded, profile=None, overrides=()) -> Profile:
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


def _evaluate(model_path, *, profile, overrides, episodes, baselines, out_dir, logger, quick, objects, seed, noise,
              clutter, isolation, clutter_cap, experiments, counts, pictures, proposal_seed, log, progress) -> dict:
    from torchrl_pp.eval.insertion import insertion_count, insertion_experiment, insertion_tolerance, tolerance_count
    from torchrl_pp.eval.multistep import multistep_experiment, sequence_experiment
    from torchrl_pp.eval.placement import run_placement
    from torchrl_pp.eval.selection import selection_experiment

    experiments = list(EXPERIMENTS if experiments is None else experiments)
    bad = [e for e in experiments if e not in EXPERIMENTS]
    if bad:
        raise UserError(f"unknown experiment(s) {bad}.", f"choose from {', '.join(EXPERIMENTS)}")
    if proposal_seed not in ("scene", "run"):
        raise UserError(f"proposal_seed {proposal_seed!r} is not a choice.", "give 'scene' or 'run'")
    objects = _resolve_objects(objects)
    loaded = load_model(model_path)
    prof = resolve_profile(loaded, profile, overrides)
    recipe = loaded.recipe or {}
    policy_cfg, env_cfg = recipe.get("policy", {}), recipe.get("env", {})
    trained = env_cfg.get("object_set", "primitives")
    rgb = bool(env_cfg.get("rgb", False))
    rotations = int(policy_cfg.get("rotations", 37))
    n = dict(QUICK_COUNTS if quick else FULL_COUNTS)
    if episodes:
        n["placement"] = int(episodes) if not quick else min(int(episodes), QUICK_COUNTS["placement"])
    n.update(counts or {})
    opt = dict(QUICK_OPTIONS if quick else FULL_OPTIONS)
    if clutter_cap is not None:
        if int(clutter_cap) < 2:
            raise UserError(f"--clutter-cap {clutter_cap} leaves no clutter.", "give at least 2 objects, or use --no-clutter")
        opt["clutter_cap"] = int(clutter_cap)
    out_dir = Path(out_dir) if out_dir else loaded.path.parent / f"eval-{datetime.now():%Y%m%d-%H%M%S}"
    out_dir.mkdir(parents=True, exist_ok=True)
    systems = make_systems(loaded.nets, rotations=rotations, proposals=prof.proposals, seed=seed, baselines=baselines,
                           scene_seeded=proposal_seed == "scene", **_system_kwargs(prof))
    models = [s for s in systems if s.name in ("default", "separated", "oracle")]
    record = PictureRecorder(out_dir, per_tag=pictures)
    place_sets = [objects] if objects else list(dict.fromkeys([trained, "screws", "unknown"]))
    select_sets = [objects] if objects else list(dict.fromkeys([trained, "unknown"]))
    settings = tuple(s for s, on in (("isolation", isolation), ("clutter", clutter is None or clutter)) if on)
    if not settings:
        raise UserError("--no-isolation with --no-clutter leaves no setting to evaluate.", "drop one of them")

    results = {"model": str(loaded.path), "trained_objects": trained, "noise": noise, "quick": quick, "seed": seed,
               "rotations": rotations, "proposals": prof.proposals, "profile": prof.to_dict(),
               **_profile_keys(prof), "proposal_seed": proposal_seed, "counts": n, "episodes": n["placement"],
               "experiments": experiments, "settings": list(settings), "options": dict(opt), "timing_s": {}}
    if not _shipped(loaded.path):
        results["next"] = next_steps()
    t_all = time.time()
    from torchrl_pp.envs import PickPlaceEnv

    env = PickPlaceEnv(object_set=trained, num_objects=1, goal_mode="random", noise=noise, rgb=rgb, seed=seed,
                       **prof.env_kwargs())

    def timed(name, fn, total: int, unit: str):
        """Run one experiment under its progress bar (``total`` ``unit`` s) and time it."""
        t0 = time.time()
        log(f"eval: {name} ...")
        with progress_bar(name, total, unit=unit, enabled=progress) as bar:
            results[name] = fn(bar)
        results["timing_s"][name] = round(time.time() - t0, 1)

    if "placement" in experiments:
        timed("placement", lambda bar: run_placement(systems, object_sets=place_sets, settings=settings,
                                                     episodes=n["placement"], seed=seed, noise=noise, rgb=rgb,
                                                     record=record, log=log, budget=opt["budget"],
                                                     clutter_cap=opt["clutter_cap"], env=env, progress=bar),
              len(systems) * len(place_sets) * len(settings) * n["placement"], "placement")
    if "noise_off" in experiments:
        timed("noise_off", lambda bar: run_placement([systems[0]], object_sets=[place_sets[0]], settings=("isolation",),
                                                     episodes=n["noise_off"], seed=seed, noise=not noise, rgb=rgb,
                                                     log=log, budget=opt["budget"], env=env, progress=bar),
              n["noise_off"], "placement")
    if "selection" in experiments:
        timed("selection", lambda bar: {str(o): selection_experiment(systems, object_set=o, trials=n["selection"],
                                                                     seed=seed + 10_000 + 1000 * i, noise=noise,
                                                                     rgb=rgb, record=record, log=log, env=env,
                                                                     progress=bar)
                                        for i, o in enumerate(select_sets)},
              len(select_sets) * len(systems) * n["selection"], "trial")
    if "insertion" in experiments:
        timed("insertion", lambda bar: insertion_experiment(models, tries=n["insertion"], seed=seed + 20_000,
                                                            noise=noise, rgb=rgb, settings=settings, record=record,
                                                            log=log, clutter_cap=opt["clutter_cap"],
                                                            grasp_retries=prof.grasp_retries, env=env, progress=bar),
              insertion_count(len(models), tries=n["insertion"], settings=settings), "try")
    if "tolerance" in experiments:  # the oracle's place perturbed: what the holes ask (quick: two perturbations)
        grid = {"shifts_mm": (0.0, 3.0), "turns_deg": ()} if quick else {}
        timed("tolerance", lambda bar: insertion_tolerance(tries=n["tolerance"], seed=seed + 20_000, noise=noise,
                                                           log=log, env=env, progress=bar, **grid),
              tolerance_count(tries=n["tolerance"], **grid), "try")
    if "multistep" in experiments:
        timed("multistep", lambda bar: multistep_experiment(models, object_set=trained, episodes=n["multistep"],
                                                            seed=seed + 30_000, noise=noise, rgb=rgb, record=record,
                                                            log=log, n_objects=opt["multistep_objects"], env=env,
                                                            progress=bar),
              len(models) * n["multistep"], "episode")
    if "sequence" in experiments:
        timed("sequence", lambda bar: sequence_experiment(models, object_set=trained, episodes=n["sequence"],
                                                          seed=seed + 40_000, noise=noise, rgb=rgb, record=record,
                                                          log=log, attempts=opt["attempts"], env=env, progress=bar),
              len(models) * n["sequence"], "episode")
    if noise is False and "noise_off" in results:  # the comparison run had the noise on: name it so
        results["noise_on"] = results.pop("noise_off")
    env.close()
    results["wall_time_s"] = round(time.time() - t_all, 1)

    md = report_markdown(results)
    files = {"report.json": out_dir / "report.json", "report.md": out_dir / "report.md"}
    if results.get("placement"):
        files["placement_error.png"] = Path(placement_chart(results["placement"], out_dir / "placement_error.png"))
    if results.get("selection"):
        files["selection.png"] = Path(selection_chart(results["selection"], out_dir / "selection.png"))
    results["pictures"] = [str(Path(f).relative_to(out_dir)) for f in record.files]
    (out_dir / "report.md").write_text(md)
    (out_dir / "report.json").write_text(json.dumps(results, indent=2, default=str))
    log_results(logger, {k: v for k, v in results.items() if k not in ("counts", "seed", "rotations", "proposals")})
    return {"results": results, "markdown": md, "out_dir": str(out_dir)}


def parse_counts(items) -> dict:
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


def evaluate_cli(args) -> None:
    """``torchrl-pp eval CHECKPOINT [--profile NAME|FILE] [profile.FIELD=VALUE ...] [--quick] [--only EXP ...] ...``.

    The model's own profile unless ``--profile``; a progress bar per experiment on stderr unless ``--no-progress``.
    """
    overrides = split_overrides(args)
    counts = parse_counts(getattr(args, "counts", None))
    report = evaluate_model(args.checkpoint, profile=getattr(args, "profile", None), overrides=overrides,
                            episodes=args.episodes, quick=args.quick, objects=args.objects, counts=counts or None,
                            out_dir=args.out, seed=args.seed, noise=not args.no_noise,
                            experiments=getattr(args, "only", None) or None,
                            baselines=not getattr(args, "no_baselines", False),
                            clutter=not getattr(args, "no_clutter", False),
                            isolation=not getattr(args, "no_isolation", False), clutter_cap=getattr(args, "clutter_cap", None),
                            threads=getattr(args, "threads", 1), proposal_seed=getattr(args, "proposal_seed", "scene"),
                            progress=not getattr(args, "no_progress", False))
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
