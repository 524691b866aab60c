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

from torchrl_pp.config import align_candidates_option
from torchrl_pp.errors import UserError
from torchrl_pp.eval.common import PictureRecorder, bar_safe_log, log_results, make_systems, progress_bar
from torchrl_pp.eval.placement import CLUTTER_OBJECTS, placement_experiment  # noqa: F401
from torchrl_pp.eval.report import PAPER_PLACEMENT, placement_chart, report_markdown, selection_chart  # noqa: F401
from torchrl_pp.model_io import load_model

__all__ = ["evaluate_model", "evaluate_cli", "EXPERIMENTS", "FULL_COUNTS", "QUICK_COUNTS", "placement_experiment",
           "make_systems", "report_markdown"]

EXPERIMENTS = ("placement", "noise_off", "selection", "insertion", "tolerance", "multistep", "sequence")
# Episode counts of the full suite (fits ~30 min on a 2-core CPU with a quickstart-size model) and of --quick.
# Measured (2-core CPU, untrained quickstart-size model, every grasp failing = full step
# budgets): one third of these counts took 139 s, so the full suite takes ~12 min.
FULL_COUNTS = {"placement": 30, "noise_off": 30, "selection": 50, "insertion": 20, "tolerance": 10, "multistep": 10,
               "sequence": 5}
QUICK_COUNTS = {"placement": 1, "noise_off": 1, "selection": 2, "insertion": 1, "tolerance": 1, "multistep": 1,
                "sequence": 1}
# --quick also: clutter capped at 8 objects, 3 objects in the multi-object goal, 2 actions per placement run
# Measured: `torchrl-pp eval models/quickstart.pt --quick` took 33-44 s on a 2-core CPU (OMP_NUM_THREADS=2, --threads 1).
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


def evaluate_model(model_path, *, episodes: int | None = None, baselines: bool = True, out_dir=None, logger=None,
                   quick: bool = False, objects: str | None = None, seed: int = 10_000, noise: bool = True,
                   clutter: bool | None = None, isolation: bool = True, clutter_cap: int | None = None, experiments=None,
                   counts: dict | None = None, pictures: int = 1, threads: int | None = 1,
                   place_rotations: int | None = None, rerank_top: int | None = None,
                   rerank_merge_weight: float | None = None, align_place: bool | None = None,
                   align_fine: int | None = None, align_candidates: int | None = None, proposal_seed: str = "scene",
                   avoid_failed_grasp_mm: float = 0.0, in_hand_look: bool = False, place_search_mm: float = 0.0,
                   grasp_retries: int = 0, reject_mismatch: float = 0.0, reject_height_mm: float = 0.0,
                   avoid_memory: int = 1, goal_prior_mm: float = 0.0, log=print, progress: bool | None = False) -> dict:
    """Run the evaluation suite on a model and write the report.

    Args:
        model_path: a ``model.pt``, a run folder or its ``checkpoints/`` folder.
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
        place_rotations: place angles over the full turn (0: the grasp's half turn; default:
            the recipe's ``policy.place_rotations``).
        rerank_top: pairs re-ranked by the model's Window Match NN (0: off; default: the
            recipe's ``policy.rerank_top``).
        rerank_merge_weight: the Merge NN's weight in the re-ranked score (default: the recipe's).
        align_place: refine the models' greedy places by :mod:`torchrl_pp.place_alignment`
            (default: the recipe's ``policy.align_place``).
        align_fine: with ``align_place``, the cameras also render heights this many times finer and
            the alignment reads those (1: the nets' images; default: the recipe's ``policy.align_fine``,
            3 where it has none).
        align_candidates: with ``align_place``, the grasps tried until one's fit passes the
            alignment's check (1: the chosen one only; default: the recipe's ``policy.align_candidates``).
        avoid_failed_grasp_mm: after a failed grasp the models' next grasp keeps this far (mm) from it
            (0: off, the paper; ``PickPlacePolicy(avoid_failed_grasp=...)``, ours).
        avoid_memory: with it, from each of the last this many failed grasps since a successful one
            (1: the last only; ``PickPlacePolicy(avoid_memory=...)``).
        goal_prior_mm: the models' grasps are kept this close (mm) to where the goal's object's heights
            match best in the grasp image (``PickPlacePolicy(goal_prior=...)``, on ``align_fine`` times finer
            pictures; ours; 0: off, the paper's nets alone choose the object).
        in_hand_look: every system's place is refined in the cell by a look at the held object from
            under the hand (``PickPlaceEnv(in_hand_look=True)``, on ``align_fine`` times finer
            pictures; ours, the paper's cell has no such camera).
        place_search_mm: a guarded place in the cell searching out to this radius (mm) where the
            descent stops well above the height the images expect (``PickPlaceEnv(place_search=...)``;
            ours; 0: off, the paper's place). Only the models' aligned places say what to expect.
        grasp_retries: in the insertion experiment, a try whose grasp closes on nothing, or whose object
            the cell set back (``reject_mismatch``), acts again on the new images, at most this many times
            (ours; 0: one action per try). A wrong object placed stays a failure, as the paper counts it.
        reject_mismatch: with ``in_hand_look``, the cell sets an object back where the look's fit differs
            from the goal's object on more than this share of the pixels (``PickPlaceEnv(reject_mismatch=...)``;
            ours; 0: off); with ``grasp_retries`` the insertion then acts again.
        reject_height_mm: with ``in_hand_look``, the cell also sets an object back whose height differs from
            the goal's object's by more than this (mm; ``PickPlaceEnv(reject_height=...)``; ours; 0: off).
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
        ``{"results": dict, "markdown": str, "out_dir": str}``.

    Raises:
        UserError: missing model, missing or empty ``objects`` folder, unknown experiment.

    Examples:
        >>> evaluate_model("runs/quickstart-x", experiments=["selection"], counts={"selection": 20})  # doctest: +SKIP
    """
    import torch

    log = log or (lambda *a, **k: None)
    old_threads = torch.get_num_threads()
    if threads:
        torch.set_num_threads(int(threads))
    try:
        return _evaluate(model_path, episodes=episodes, baselines=baselines, out_dir=out_dir, logger=logger, quick=quick,
                         objects=objects, seed=seed, noise=noise, clutter=clutter, isolation=isolation,
                         clutter_cap=clutter_cap,
                         experiments=experiments, counts=counts, pictures=pictures, place_rotations=place_rotations,
                         rerank_top=rerank_top, rerank_merge_weight=rerank_merge_weight, align_place=align_place,
                         align_fine=align_fine, align_candidates=align_candidates, proposal_seed=proposal_seed,
                         avoid_failed_grasp_mm=avoid_failed_grasp_mm, in_hand_look=in_hand_look,
                         place_search_mm=place_search_mm, grasp_retries=grasp_retries,
                         reject_mismatch=reject_mismatch, reject_height_mm=reject_height_mm, avoid_memory=avoid_memory,
                         goal_prior_mm=goal_prior_mm, log=bar_safe_log(log) if progress is not False else log,
                         progress=progress)
    finally:
        torch.set_num_threads(old_threads)


def _evaluate(model_path, *, episodes, baselines, out_dir, logger, quick, objects, seed, noise, clutter, isolation,
              clutter_cap,
              experiments, counts, pictures, place_rotations, rerank_top, rerank_merge_weight, align_place,
              align_fine, align_candidates, proposal_seed, avoid_failed_grasp_mm, in_hand_look, place_search_mm,
              grasp_retries, reject_mismatch, reject_height_mm, avoid_memory, goal_prior_mm, log, progress) -> dict:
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
    recipe = loaded.recipe or {}
    policy_cfg, env_cfg = recipe.get("policy", {}), recipe.get("env", {})
    trained = env_cfg.get("object_set", "primitives")
    rgb = bool(env_cfg.get("rgb", False))
    rotations = int(policy_cfg.get("rotations", 37))
    proposals = int(policy_cfg.get("proposals", 200))
    if place_rotations is None:
        place_rotations = int(policy_cfg.get("place_rotations", 0))
    if place_rotations < 0:
        raise UserError(f"--place-rotations {place_rotations} is negative.", "give 0 (the half turn) or a count, e.g. 81")
    rerank_top = int(policy_cfg.get("rerank_top", 0)) if rerank_top is None else int(rerank_top)
    if rerank_merge_weight is None:
        rerank_merge_weight = float(policy_cfg.get("rerank_merge_weight", 0.0))
    if rerank_top < 0:
        raise UserError(f"--rerank-top {rerank_top} is negative.", "give 0 (off) or a count of pairs, e.g. 200")
    if rerank_top and loaded.nets.match is None:
        raise UserError(f"--rerank-top {rerank_top}: the model '{model_path}' has no Window Match NN.",
                        "train one (policy.window_match=true) or drop --rerank-top")
    align_place = bool(policy_cfg.get("align_place", False)) if align_place is None else bool(align_place)
    align_fine = int(policy_cfg.get("align_fine", 3)) if align_fine is None else int(align_fine)
    if align_fine < 1:
        raise UserError(f"--align-fine {align_fine} is not a factor >= 1.", "give 3 (1.04 mm pixels) or 1 (the nets' images)")
    align_candidates = align_candidates_option(align_candidates, policy_cfg)
    avoid_failed_grasp_mm = float(avoid_failed_grasp_mm or 0.0)
    if avoid_failed_grasp_mm < 0:
        raise UserError(f"--avoid-failed-grasp {avoid_failed_grasp_mm:g} is negative.", "give 0 (off) or a distance in mm, e.g. 15")
    place_search_mm = float(place_search_mm or 0.0)
    if not 0 <= place_search_mm <= 10:
        raise UserError(f"--place-search {place_search_mm:g} is not a radius in 0..10 mm.", "give 0 (off) or e.g. 2.8")
    if place_search_mm and not align_place:
        raise UserError("--place-search without --align-place: only the aligned plan says how high the object should rest.",
                        "add --align-place")
    grasp_retries = int(grasp_retries or 0)
    if grasp_retries < 0:
        raise UserError(f"--grasp-retries {grasp_retries} is negative.", "give 0 (one action per try) or a count, e.g. 2")
    goal_prior_mm = float(goal_prior_mm or 0.0)
    if not 0 <= goal_prior_mm <= 100:
        raise UserError(f"--goal-prior {goal_prior_mm:g} is not a distance in 0..100 mm.", "give 0 (off) or e.g. 20")
    avoid_memory = int(avoid_memory or 1)
    if avoid_memory < 1:
        raise UserError(f"--avoid-memory {avoid_memory} is not a count >= 1.", "give 1 (the last failed grasp) or e.g. 4")
    reject_mismatch = float(reject_mismatch or 0.0)
    if not 0 <= reject_mismatch < 1:
        raise UserError(f"--reject-mismatch {reject_mismatch:g} is not a share in 0..1.", "give 0 (off) or e.g. 0.04")
    reject_height_mm = float(reject_height_mm or 0.0)
    if not 0 <= reject_height_mm <= 100:
        raise UserError(f"--reject-height {reject_height_mm:g} is not a height in 0..100 mm.", "give 0 (off) or e.g. 3")
    for flag, on in (("--reject-mismatch", reject_mismatch), ("--reject-height", reject_height_mm)):
        if on and not in_hand_look:
            raise UserError(f"{flag} without --in-hand-look: only the look under the hand sees which object is held.",
                            "add --in-hand-look")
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
    systems = make_systems(loaded.nets, rotations=rotations, proposals=proposals, seed=seed, baselines=baselines,
                           place_rotations=place_rotations, rerank_top=rerank_top,
                           rerank_merge_weight=rerank_merge_weight, align_place=align_place,
                           align_candidates=align_candidates, avoid_failed_grasp=avoid_failed_grasp_mm / 1000,
                           avoid_memory=avoid_memory, goal_prior=goal_prior_mm / 1000,
                           scene_seeded=proposal_seed == "scene")
    models = [s for s in systems if s.name in ("default", "separated", "oracle")]
    record = PictureRecorder(out_dir, per_tag=pictures)
    place_sets = [objects] if objects else list(dict.fromkeys([trained, "screws", "unknown"]))
    select_sets = [objects] if objects else list(dict.fromkeys([trained, "unknown"]))
    settings = tuple(s for s, on in (("isolation", isolation), ("clutter", clutter is None or clutter)) if on)
    if not settings:
        raise UserError("--no-isolation with --no-clutter leaves no setting to evaluate.", "drop one of them")

    results = {"model": str(loaded.path), "trained_objects": trained, "noise": noise, "quick": quick, "seed": seed,
               "rotations": rotations, "place_rotations": place_rotations,
               "rerank_top": rerank_top, "rerank_merge_weight": rerank_merge_weight, "align_place": align_place,
               "align_fine": align_fine if align_place else None,
               "align_candidates": align_candidates if align_place else None,
               "proposal_seed": proposal_seed, "avoid_failed_grasp_mm": avoid_failed_grasp_mm,
               "in_hand_look": bool(in_hand_look), "in_hand_fine": align_fine if in_hand_look else None,
               "place_search_mm": float(place_search_mm), "grasp_retries": grasp_retries,
               "reject_mismatch": reject_mismatch, "reject_height_mm": reject_height_mm, "avoid_memory": avoid_memory,
               "goal_prior_mm": goal_prior_mm, "proposals": proposals, "counts": n, "episodes": n["placement"],
               "experiments": experiments, "settings": list(settings), "options": dict(opt), "timing_s": {}}
    t_all = time.time()
    from torchrl_pp.envs import PickPlaceEnv

    env = PickPlaceEnv(object_set=trained, num_objects=1, goal_mode="random", noise=noise, rgb=rgb, seed=seed,
                       fine_images=align_fine if (align_place or in_hand_look or goal_prior_mm) else 1, in_hand_look=bool(in_hand_look),
                       place_search=place_search_mm / 1000, reject_mismatch=reject_mismatch,
                       reject_height=reject_height_mm / 1000)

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
                                                            grasp_retries=grasp_retries, env=env, progress=bar),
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


def evaluate_cli(args) -> None:
    """``torchrl-pp eval CHECKPOINT [--quick] [--objects PATH] [--only EXP ...] [--counts EXP=N ...] [--no-progress] ...``.

    A progress bar per experiment on stderr unless ``--no-progress``.
    """
    counts = parse_counts(getattr(args, "counts", None))
    report = evaluate_model(args.checkpoint, episodes=args.episodes, quick=args.quick, objects=args.objects, counts=counts or None,
                            out_dir=args.out, seed=args.seed, noise=not args.no_noise,
                            experiments=getattr(args, "only", None) or None,
                            baselines=not getattr(args, "no_baselines", False),
                            clutter=not getattr(args, "no_clutter", False),
                            isolation=not getattr(args, "no_isolation", False), clutter_cap=getattr(args, "clutter_cap", None),
                            threads=getattr(args, "threads", 1), place_rotations=getattr(args, "place_rotations", None),
                            rerank_top=getattr(args, "rerank_top", None),
                            rerank_merge_weight=getattr(args, "rerank_merge_weight", None),
                            align_place=getattr(args, "align_place", None),
                            align_fine=getattr(args, "align_fine", None),
                            align_candidates=getattr(args, "align_candidates", None),
                            proposal_seed=getattr(args, "proposal_seed", "scene"),
                            avoid_failed_grasp_mm=getattr(args, "avoid_failed_grasp", 0.0),
                            grasp_retries=getattr(args, "grasp_retries", 0),
                            reject_mismatch=getattr(args, "reject_mismatch", 0.0),
                            reject_height_mm=getattr(args, "reject_height", 0.0),
                            avoid_memory=getattr(args, "avoid_memory", 1),
                            goal_prior_mm=getattr(args, "goal_prior", 0.0),
                            in_hand_look=getattr(args, "in_hand_look", False),
                            place_search_mm=getattr(args, "place_search", 0.0),
                            progress=not getattr(args, "no_progress", False))
    print(report["markdown"])
    print(f"report: {report['out_dir']}/report.md")
