"""Recipe configuration: typed dataclasses, YAML recipes and ``key=value`` overrides.

A recipe is a short YAML file whose sections mirror :class:`RecipeConfig`. Every field has a
one-line doc (its ``help`` metadata) that ``torchrl-pp train --help`` prints. Overrides use
dotted keys, as TorchRL's sota-implementations do with Hydra::

    torchrl-pp train quickstart collect.total_actions=400 train.lr=1e-4 logger.backend=csv

Examples:
    >>> from torchrl_pp.config.recipe import load_recipe
    >>> cfg = load_recipe("quickstart", ["train.batch_size=32"])
    >>> cfg.train.batch_size
    32
"""
from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from torchrl_pp.config.fields import doc_field as _f
from torchrl_pp.errors import UserError




@dataclass
class RunConfig:
    name: str = _f("run", "Run name; the run folder is out_dir/name-<timestamp>.")
    out_dir: str = _f("runs", "Folder that holds run folders.")
    seed: int = _f(0, "Seed of the env, the nets and every sampler.")
    threads: int = _f(0, "torch threads in the learner (0: torch's default).")
    worker_threads: int = _f(1, "torch threads in each collector process (multi_sync, multi_async, ray).")


@dataclass
class EnvConfig:
    object_set: str = _f("primitives", "Object set: primitives, screws, unknown, or a folder of meshes.")
    noise: bool = _f(True, "Depth-camera noise model (1 mm noise, shadows, pose jitter).")
    rgb: bool = _f(False, "RGBD images (4 channels) instead of depth only.")
    max_failed_grasps: int = _f(12, "Swap bins after this many failed grasps in a row.")
    respawn_every: int = _f(1, "Replace the objects with a fresh uniform draw at every this many bin swaps, so that training sees every type of the set (0: keep the objects of each curriculum stage).")


@dataclass
class CurriculumStage:
    until_actions: int = _f(0, "The stage lasts until this many actions were collected (0: forever).")
    num_objects: int | list = _f(1, "Objects in the grasp bin at each bin reset: a count, or [low, high] to draw one uniformly at each reset.")
    object_set: str = _f("", "Object set of the stage ('' keeps env.object_set).")

    def __post_init__(self):
        n = self.num_objects
        low_high = tuple(n) if isinstance(n, (list, tuple)) else (n, n)
        if not (len(low_high) == 2 and all(type(v) is int for v in low_high) and 0 <= low_high[0] <= low_high[1] <= 100):
            raise UserError(f"'curriculum[].num_objects' must be a count 0..100 or [low, high] with low <= high, got {n!r}.",
                            "write e.g. num_objects: 6 or num_objects: [6, 25]")
        if isinstance(n, (list, tuple)):
            self.num_objects = low_high


@dataclass
class PolicyConfig:
    rotations: int = _f(37, "Image rotations evaluated per action (paper: 37).")
    place_rotations: int = _f(0, "Place angles over the full turn, e.g. 81 (the half turn's 4.4 deg step), so an object without symmetry can reach any goal orientation; 0: the grasp's half-turn set (the paper).")
    proposals: int = _f(200, "N grasp and N place proposals merged (paper: 200; 1 = separated).")
    alpha: float = _f(6.0, "Proposal sampling exponent: p ∝ psi^alpha (paper: 6).")
    width: float = _f(1.0, "Channel-width multiplier of the nets (1.0 = the paper's sizes).")
    primitives: int = _f(4, "Number of grasp primitives (pre-shaped openings).")
    embedding: int = _f(48, "Size of the grasp and place embeddings z_g, z_p.")
    merge_input: str = _f("difference", "What the Merge NN sees of z_g and z_p: difference (z_g - z_p, the paper), difference_product ([z_g - z_p, z_g * z_p]) or concat ([z_g, z_p]). A model trained with difference loads into the others unchanged, to train on.")
    window_match: bool = _f(False, "Add a Window Match NN (ours): it compares the grasp window with the place pair pixel by pixel, trained with the Merge NN's term; a model without one trains it on from fresh weights (e.g. in an offline phase).")
    rerank_top: int = _f(0, "Greedy inference re-ranks this many best pairs (by psi * xi) with the Window Match NN (0: off; needs policy.window_match).")
    rerank_merge_weight: float = _f(0.0, "Re-ranked pairs score log psi + w * log xi + log xi_w (0: the Window Match NN replaces the Merge NN there; 1: both).")
    align_place: bool = _f(False, "Greedy inference lays the grasp image's heights onto the object the goal adds and moves the chosen place to match, searched over every turn (ours, torchrl_pp.policy.place_alignment; no object model).")
    align_candidates: int = _f(1, "With align_place, grasps tried in all: where the chosen grasp's fit fails the alignment's check (another object, or the right one lying on a side or leaning), the next grasps in the ranking are aligned in turn and the first that fits is taken (1: the chosen grasp always).")
    align_fine: int = _f(3, "With align_place, the evaluation's and checkpoint selection's cameras also render heights this many times finer (3: 1.04 mm pixels, a camera's picture before it is scaled to the nets'), and the alignment reads those (1: the nets' 3.125 mm images; training's collectors always align on those).")


@dataclass
class ExplorationConfig:
    bootstrap_grasp: str = _f("oracle", "Grasp policy before the model takes over: oracle or random.")
    bootstrap_grasp_spread: float = _f(0.0, "The oracle's grasps move along their contact faces to a random point over this share (0 to 1) of the length where the pads hold the object (0: the faces' centre, which only an object model knows).")
    bootstrap_grasp_share: float = _f(0.5, "Share of bootstrap grasps from that policy; the rest are random (failures teach the Grasp NN).")
    bootstrap_actions: int = _f(300, "Actions with the bootstrap grasp policy and random places.")
    eps_start: float = _f(0.8, "epsilon of epsilon-sample at the end of the bootstrap.")
    eps_end: float = _f(0.1, "epsilon reached after eps_decay_actions.")
    eps_decay_actions: int = _f(1000, "Actions over which epsilon decays linearly.")
    greedy_after: int = _f(0, "Switch from epsilon-sample to epsilon-greedy after this many actions (0: never).")


@dataclass
class CollectConfig:
    total_actions: int = _f(1000, "Pick-and-place actions to collect in the whole run.")
    actions_per_batch: int = _f(20, "Actions per collector batch (one weight sync each).")
    workers: int = _f(1, "Collector processes, each with a SAPIEN env (backends multi_sync, multi_async, ray; sync runs one env in-process).")
    backend: str = _f("sync", "Collector: sync, multi_sync, multi_async, or ray.")
    buffer_size: int = _f(100000, "Transitions the replay buffer holds (memmapped in the run folder).")
    max_restarts: int = _f(5, "Collector failures (dead worker, simulator error) tolerated before the run stops.")
    ray_address: str = _f("", "backend=ray: address of a running Ray cluster ('' starts or finds a local one).")
    ray_gpus_per_worker: float = _f(0.0, "backend=ray: GPUs each collector actor asks for.")


@dataclass
class TrainConfig:
    batch_size: int = _f(64, "Training samples per gradient step.")
    lr: float = _f(2e-4, "Adam learning rate (paper: 2e-4).")
    weight_decay: float = _f(1e-3, "L2 weight decay (authors' code: 1e-3).")
    updates_per_batch: int = _f(20, "Gradient steps after each collector batch.")
    min_transitions: int = _f(50, "Transitions in the buffer before training starts.")
    grasp_weight: float = _f(1.0, "Loss weight of the grasp reward.")
    place_weight: float = _f(1.0, "Loss weight of the Place NN's xi_p.")
    merge_weight: float = _f(2.0, "Loss weight of the final place reward xi (paper doubles it).")
    match_weight: float = _f(1.0, "Loss weight of the Window Match NN's term (policy.window_match).")
    sample_mix: dict = _f(
        {"hindsight": 0.25, "further_hindsight": 0.1, "negative_foresight": 0.1,
         "augmented_hindsight": 0.25, "goal": 0.1, "other_hindsight": 0.1, "other_grasp": 0.1, "grasp_only": 0.1},
        "Share of each sample type in a batch (grasp_only: grasps of all transitions, for the Grasp NN only; other_grasp: hindsight with another action's grasp, for the Merge NN only).",
    )
    ema_decay: float = _f(0.0, "Keep an exponential moving average of the weights and BatchNorm statistics (e.g. 0.995); the model file, checkpoint selection and evaluation use it (0: off).")
    lr_anneal_actions: int = _f(0, "Cosine-anneal the learning rate to lr * lr_final_factor over the last this many actions of collection (0: constant).")
    lr_final_factor: float = _f(0.1, "End of the annealing, as a fraction of lr (the offline phase runs at it).")
    jiggle_mode: list = _f([0.006, 0.006, 0.32], "Augmented hindsight: most likely jiggle per component (m, m, rad; the authors' code's 6 mm, 6 mm, 0.32 rad); smaller asks the nets for finer ranking.")
    jiggle_max: list = _f([0.05, 0.05, 1.5], "Augmented hindsight: largest jiggle per component (m, m, rad; the minimum stays 1 mm, 1 mm, 0.06 rad).")
    jiggle_turn_only: float = _f(0.0, "Augmented hindsight: share of jiggles that only turn (at least 3.4 deg, no move), near misses the paper's 'at least 1 mm or 3 deg' allows (0: the authors' code; docs/experiments/2026-12-19-training-sample-defects.md measured a third of each kind worse).")
    jiggle_move_only: float = _f(0.0, "Augmented hindsight: share of jiggles that only move (at least 1 mm per axis, no turn); the rest both move and turn (0: the authors' code).")
    jiggle_log_uniform: bool = _f(False, "Augmented hindsight: log-uniform magnitudes from 1 mm / 3.4 deg to train.jiggle_max (the move in any direction), so near misses are common (false: the authors' triangular draws with train.jiggle_mode).")
    half_turn: float = _f(0.0, "Share of training samples of every type seen with the gripper turned by a half turn (all windows at theta + pi: the same action for a parallel gripper, so labels stay), so the Place and Merge NN learn the full turn that policy.place_rotations reaches (ours; 0: off).")
    offline_half_turn: float = _f(-1.0, "Offline phase: train.half_turn for that phase alone (docs/experiments/paper_fullbin_halfturn.yaml: 0.5 offline, 0 while collecting; -1: train.half_turn).")
    grasp_jiggle_flip: float = _f(0.3, "Grasp jiggle: share of its negatives that turn the grasp window by a half turn (the object the other way round in the hand) instead of moving it along the jaws.")
    init_model: str = _f("", "Start the nets from this model file's weights, e.g. models/general.pt, to train on (fine-tune) rather than from scratch; policy.width, primitives, embedding and env.rgb must match it ('' : from scratch).")
    offline_updates: int = _f(0, "Gradient steps on the whole buffer after collection ends (the authors trained offline for many epochs); with checkpoint selection on they train the selected model with a fresh Adam state, and their result is the run's model.")
    offline_sample_mix: dict = _f({}, "Offline phase: share of each sample type in a batch ({}: train.sample_mix); it may add types the collection's mix lacks (e.g. turn_jiggle). paper_fullbin's other_grasp 0.5 beside the default weights (a third of each batch) taught the Merge NN which object is in the hand (docs/experiments/2026-12-16-offline-other-grasp-phase.md).")
    offline_seed: int = _f(-1, "Offline phase: reseed its draws (sample indices, every sample transform, dropout) with this seed at its first step, so the same phase can be drawn again from the same collection (-1: the run's own streams, which a resume restores).")
    offline_nets: list = _f([], "Offline phase: train only these nets (grasp, place, merge, match); the others keep their weights bitwise, frozen in eval mode, e.g. [match] to train a Window Match NN on beside a model's nets ([]: all).")
    offline_from: str = _f("", "Offline phase: start from this model file's weights, e.g. models/general.pt, instead of the run's selected model best_model.pt ('': the selected model); its nets must be the recipe's.")
    offline_checkpoint_every: int = _f(100, "Offline phase: checkpoint and write the model every this many gradient steps.")
    confident_threshold: float = _f(0.7, "Goals whose predicted contrastive loss is above this leave the noise set.")
    confident_after_updates: int = _f(0, "Apply confident learning after this many gradient steps (0: never).")


@dataclass
class EvalConfig:
    episodes: int = _f(20, "Evaluation placements per setting at the end of training.")
    baselines: bool = _f(True, "Also evaluate the random and separated baselines and the oracle.")
    experiments: list = _f(["placement"], "Experiments at the end of training (placement, selection, insertion, multistep); `torchrl-pp eval` runs all.")
    clutter: bool = _f(False, "Also evaluate in clutter at the end of training.")
    reference_model: str = _f("", "Also measure this model (e.g. models/general.pt) in the run's profile, default against separated system in isolation, and end with both models' Merge NN gain: what the method reaches at scale beside a small run's figures ('': none).")


@dataclass
class LoggerConfig:
    backend: str = _f("wandb", "Tracking: wandb, csv or none.")
    mode: str = _f("offline", "wandb mode: offline (no network, `wandb sync` later) or online.")
    project: str = _f("torchrl-pp", "wandb project.")
    picture_every: int = _f(200, "Log heatmap and before/goal/result pictures every this many actions.")


@dataclass
class CheckpointConfig:
    every_actions: int = _f(100, "Save nets, optimiser, buffer state and counters every this many actions.")
    keep_last: int = _f(2, "Checkpoints kept in the run folder's rotation.")
    keep_models_at: list = _f([], "Also keep the model file at each of these action counts, as milestones/model_ACTIONS.pt (written after the first collector batch that reaches the count; the file's info holds the actions it saw), for a curve of the figures against actions ([]: none).")
    select_placements: int = _f(0, "At every checkpoint, score the model on this many held-out isolation placements and keep the best as best_model.pt, which the final evaluation then takes (0: off).")
    select_after_actions: int = _f(0, "Checkpoint selection starts at this many actions (earlier models are not candidates).")
    select_measure: str = _f("image", "What checkpoint selection scores: image (the placement error measured from the result and goal heightmaps, as a real cell can) or truth (the simulator's object poses).")
    offline_select_every: int = _f(0, "Offline phase: every this many gradient steps (a multiple of train.offline_checkpoint_every) and at its end, score the model on checkpoint.select_placements held-out placements; the best is best_offline_model.pt, the run's model (0: off, the last step is).")


@dataclass
class RecipeConfig:
    recipe: str = _f("", "Recipe this config came from (set by the loader).")
    run: RunConfig = field(default_factory=RunConfig, metadata={"help": "Run folder and seed."})
    env: EnvConfig = field(default_factory=EnvConfig, metadata={"help": "The SAPIEN cell."})
    curriculum: list = _f([], "Curriculum stages, in order: until_actions, num_objects, object_set.")
    policy: PolicyConfig = field(default_factory=PolicyConfig, metadata={"help": "Nets and inference."})
    exploration: ExplorationConfig = field(default_factory=ExplorationConfig, metadata={"help": "Bootstrap, epsilon-sample, epsilon-greedy."})
    collect: CollectConfig = field(default_factory=CollectConfig, metadata={"help": "Collectors and buffer."})
    train: TrainConfig = field(default_factory=TrainConfig, metadata={"help": "Learner."})
    eval: EvalConfig = field(default_factory=EvalConfig, metadata={"help": "Final evaluation."})
    logger: LoggerConfig = field(default_factory=LoggerConfig, metadata={"help": "Experiment tracking."})
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig, metadata={"help": "Checkpoints and resume."})
    profile: str = _f("", "The trained model's default profile (torchrl_pp.config.profile): a name (paper, aligned, full) or a YAML file; eval, infer and the final evaluation act with it ('' : the paper's cell with the policy's align_* fields). Collection acts with policy.* alone.")

    def stages(self) -> list[CurriculumStage]:
        return [_build(CurriculumStage, s, "curriculum[]") for s in self.curriculum] or [CurriculumStage()]

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def recipe_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("torchrl_pp.recipes").iterdir() if p.name.endswith(".yaml"))


def _recipe_text(name_or_path: str) -> tuple[str, str]:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise UserError(f"recipe file '{name_or_path}' does not exist.", "give a path to a YAML recipe or one of: " + ", ".join(recipe_names()))
        return p.read_text(), str(p)
    res = resources.files("torchrl_pp.recipes") / f"{name_or_path}.yaml"
    if not res.is_file():
        raise UserError(f"unknown recipe '{name_or_path}'.", "use one of: " + ", ".join(recipe_names()) + ", or a path to a YAML file")
    return res.read_text(), name_or_path


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp, where: str):
    """Check (and gently convert) a YAML value against a field type; one-line error otherwise."""
    if isinstance(tp, str):
        tp = {"str": str, "int": int, "float": float, "bool": bool, "dict": dict, "list": list}.get(tp, tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType):  # e.g. int | list: the first type that fits
        for member in typing.get_args(tp):
            try:
                return _coerce(value, member, where)
            except UserError:
                pass
        names = " or ".join(_type_name(m) for m in typing.get_args(tp))
        raise UserError(f"'{where}' must be {names}, got {value!r}.", f"write {where}=<{names}>")
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if tp is float and isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            pass
    if tp is str and isinstance(value, (int, float)) and not isinstance(value, bool):
        return str(value)
    if isinstance(tp, type) and isinstance(value, tp) and not (tp is int and isinstance(value, bool)):
        return value
    raise UserError(f"'{where}' must be {_type_name(tp)}, got {value!r}.", f"write {where}=<{_type_name(tp)}>")


def _build(cls, data: Any, where: str):
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise UserError(f"'{where}' must be a mapping of fields, got {data!r}.", f"see `torchrl-pp train --help` for the fields of {where}")
    names = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    hints = typing.get_type_hints(cls)
    for k, v in data.items():
        key = f"{where}.{k}" if where else k
        if k not in names:
            raise UserError(f"unknown key '{key}'.", "known keys here: " + ", ".join(names))
        tp = hints[k]
        if dataclasses.is_dataclass(tp):
            kwargs[k] = _build(tp, v, key)
        else:
            kwargs[k] = _coerce(v, tp, key)
    return cls(**kwargs)


def _set_dotted(tree: dict, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    node = tree
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise UserError(f"override '{dotted}' goes below a value that is not a section.", "override the value itself")
        node = nxt
    node[parts[-1]] = value


def parse_overrides(overrides: list[str]) -> list[tuple[str, Any]]:
    out = []
    for o in overrides:
        if "=" not in o or o.startswith("="):
            raise UserError(f"override '{o}' is not of the form key=value.", "write e.g. train.lr=1e-4")
        k, v = o.split("=", 1)
        try:
            val = yaml.safe_load(v) if v != "" else ""
        except yaml.YAMLError:
            val = v
        out.append((k.strip(), val))
    return out


def load_recipe(name_or_path: str, overrides: list[str] | None = None) -> RecipeConfig:
    """Load a recipe by name (``recipes/NAME.yaml``) or path and apply ``key=value`` overrides.

    Args:
        name_or_path: a recipe name such as ``"quickstart"`` or a path to a YAML file.
        overrides: dotted ``key=value`` strings; values are parsed as YAML scalars.

    Raises:
        UserError: unknown recipe or key, or a value of the wrong type.
    """
    text, origin = _recipe_text(name_or_path)
    try:
        tree = yaml.safe_load(text) or {}
    except yaml.YAMLError as e:
        raise UserError(f"recipe '{origin}' is not valid YAML ({str(e).splitlines()[0]}).", "fix the file's syntax")
    if not isinstance(tree, dict):
        raise UserError(f"recipe '{origin}' must be a YAML mapping.", "start it with sections such as `collect:`")
    for k, v in parse_overrides(overrides or []):
        _set_dotted(tree, k, v)
    tree["recipe"] = origin
    cfg = _build(RecipeConfig, tree, "")
    cfg.stages()  # validates the curriculum entries
    if cfg.env.respawn_every < 0:
        raise UserError(f"env.respawn_every must be >= 0, got {cfg.env.respawn_every}.",
                        "write env.respawn_every=1 (fresh objects at every bin swap) or 0 (never)")
    if cfg.policy.place_rotations < 0:
        raise UserError(f"policy.place_rotations must be >= 0, got {cfg.policy.place_rotations}.",
                        "write 0 (the grasp's half turn, the paper) or a count over the full turn, e.g. 81")
    merge_inputs = ("difference", "difference_product", "concat")  # torchrl_pp.nets.MERGE_INPUTS (no torch here)
    if cfg.policy.merge_input not in merge_inputs:
        raise UserError(f"policy.merge_input '{cfg.policy.merge_input}' is not one of {', '.join(merge_inputs)}.",
                        "write policy.merge_input=difference (the paper) or difference_product")
    if cfg.policy.align_candidates < 1:
        raise UserError(f"policy.align_candidates={cfg.policy.align_candidates} tries no grasp.",
                        "write policy.align_candidates=1 (the chosen grasp only) or more, e.g. 8")
    if cfg.policy.align_fine < 1:
        raise UserError(f"policy.align_fine={cfg.policy.align_fine} is not a factor >= 1.",
                        "write policy.align_fine=3 (1.04 mm pixels) or 1 (the nets' images)")
    if not 0.0 <= cfg.exploration.bootstrap_grasp_spread <= 1.0:
        raise UserError(f"exploration.bootstrap_grasp_spread={cfg.exploration.bootstrap_grasp_spread} is not a share in [0, 1].",
                        "write 0 (the faces' centre) or e.g. 1 (anywhere the pads hold the object)")
    off = [m for m in cfg.checkpoint.keep_models_at if not isinstance(m, int) or isinstance(m, bool) or m <= 0]
    if off:
        raise UserError(f"checkpoint.keep_models_at holds {off}, not positive action counts.",
                        "write action counts such as [2500, 5000]")
    if cfg.profile:
        from torchrl_pp.config.profile import load_profile

        load_profile(cfg.profile)  # a one-line error now rather than at the final evaluation
    if cfg.policy.rerank_top < 0 or (cfg.policy.rerank_top and not cfg.policy.window_match):
        raise UserError(f"policy.rerank_top={cfg.policy.rerank_top} needs a count >= 0 and, above 0, policy.window_match=true.",
                        "write policy.rerank_top=0 (off), or add policy.window_match=true")
    return cfg


def config_from_dict(tree: dict) -> RecipeConfig:
    """Rebuild a config saved by :meth:`RecipeConfig.to_dict` (``resume``)."""
    return _build(RecipeConfig, tree, "")


def help_lines(cls=RecipeConfig, prefix: str = "", *, values=None) -> list[str]:
    """``key (type, default): doc`` lines for every field, for ``--help``; with ``values`` (a loaded recipe, e.g.
    ``load_recipe("quickstart")``) ``key (type, value; default D): doc``, the recipe's own value first.

    Examples:
        >>> [l.strip() for l in help_lines(values=load_recipe("quickstart")) if "policy.rotations" in l][0][:44]
        'policy.rotations (int, 9; default 37): Image'
    """
    lines = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        key = prefix + f.name
        if dataclasses.is_dataclass(tp):
            lines.append(f"{key}: {f.metadata.get('help', '')}")
            lines += help_lines(tp, key + ".", values=None if values is None else getattr(values, f.name))
        else:
            default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            if values is None or key == "recipe":
                shown = f"default {default!r}"
            else:
                value = getattr(values, f.name)
                shown = f"{value!r}" + ("" if value == default else f"; default {default!r}")
            lines.append(f"  {key} ({_type_name(tp)}, {shown}): {f.metadata.get('help', '')}")
            if key == "curriculum":
                lines += ["    " + l.strip() for l in help_lines(CurriculumStage, "curriculum[].")]
    return lines


def recipe_summaries() -> list[dict]:
    """Each shipped recipe's ``name``, one-line ``purpose`` and the ``time`` it takes on a 2-core CPU, from its
    header comment: the lines ``# purpose: ...`` and ``# time: ...`` where it has them, else the header's first
    sentence and the first duration it names.

    Examples:
        >>> q = {r["name"]: r for r in recipe_summaries()}["quickstart"]
        >>> bool(q["purpose"]), "min" in q["time"]
        (True, True)
    """
    import re

    out = []
    for name in recipe_names():
        raw = []
        for line in (resources.files("torchrl_pp.recipes") / f"{name}.yaml").read_text().splitlines():
            if not line.startswith("#"):
                break
            raw.append(line[1:])
        lines = [r.strip() for r in raw]
        fields, last = {}, None
        for r, text in zip(raw, lines):
            key, sep, rest = text.partition(":")
            if sep and key in ("purpose", "time"):
                fields[key], last = rest.strip(), key
            elif last and r.startswith("   ") and text:  # an indented line continues the field
                fields[last] += " " + text
            else:
                last = None
        header = " ".join(lines)
        if "purpose" not in fields:
            body = header.split(":", 1)[1].strip() if header.startswith(f"{name}:") else header
            fields["purpose"] = re.split(r"(?<=[.;])\s", body, maxsplit=1)[0].rstrip(".;")
        if "time" not in fields:
            found = re.search(r"\b(about [0-9][^.;]*?\b(?:min|minutes|hours?)\b[^.;]*)", header, re.IGNORECASE)
            fields["time"] = found.group(1)[0].lower() + found.group(1)[1:] if found else "not measured"
        out.append({"name": name, "purpose": fields["purpose"], "time": fields["time"]})
    return out


def align_candidates_option(value: int | None, policy: dict) -> int:
    """``--align-candidates K`` of ``eval`` and ``infer``, or a saved recipe's ``policy.align_candidates``
    (1 where it has none); a count below 1 is a one-line error.

    Examples:
        >>> align_candidates_option(None, {"align_candidates": 8}), align_candidates_option(2, {})
        (8, 2)
    """
    k = int(policy.get("align_candidates", 1)) if value is None else int(value)
    if k < 1:
        raise UserError(f"--align-candidates {k} tries no grasp.", "give 1 (the chosen grasp only) or more, e.g. 8")
    return k
