"""Self-supervised training (paper §III-E), top to bottom.

The loop a reader follows here:

1. the run folder: resolved recipe, checkpoints, the memmapped buffer, logs, pictures;
2. the nets, their loss and the optimiser; the policy (fully-convolutional inference wrapped
   in the bootstrap / epsilon-sample / epsilon-greedy schedule);
3. the transition store (memmapped: a kill loses at most the batch being collected);
4. a TorchRL ``Collector`` (in-process, several processes, or Ray) over SAPIEN envs that
   carry the curriculum as an env transform;
5. per collector batch: store the transitions, step the schedule, take gradient steps on
   samples of the paper's types, push the new weights to the collectors, log, checkpoint;
6. at the end: the model file and the evaluation table.

``resume(run_dir)`` rebuilds the same objects from the run's ``config.yaml`` and restores the
last checkpoint (nets, optimiser, schedule, counters, RNG); the buffer reopens from disk
with every transition written before the kill.
"""
from __future__ import annotations

import copy
import functools
import json
import math
import os
import time
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import torch
import yaml

from torchrl_pp import keys as K
from torchrl_pp.config.recipe import RecipeConfig, config_from_dict, load_recipe
from torchrl_pp.data.recipe_sampler import make_training_sampler
from torchrl_pp.errors import UserError
from torchrl_pp.nets.model_io import MODEL_FILE, save_model
from torchrl_pp.nets.modules import make_training_graph
from torchrl_pp.nets.networks import NetConfig, PickPlaceNets
from torchrl_pp.nets.weight_average import WeightAverage, make_weight_average, served
from torchrl_pp.policy.exploration import PickPlaceExploration, RandomPickPlacePolicy
from torchrl_pp.training.collection import RestartingCollector
from torchrl_pp.training.curriculum import CurriculumTransform, SharedActionCount, Stage
from torchrl_pp.training.model_selection import BEST_MODEL_FILE

MILESTONE_DIR = "milestones"  # checkpoint.keep_models_at: the run folder's model files at those actions
ACTION_COUNT_FILE = "stored_actions.bin"  # the stored-action count the collector processes' curriculum reads


# --- run folder ---------------------------------------------------------------------------------


def make_run_dir(cfg: RecipeConfig, run_dir=None) -> Path:
    if run_dir is None:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        run_dir = Path(cfg.run.out_dir) / f"{cfg.run.name}-{stamp}"
    run_dir = Path(run_dir)
    if (run_dir / "config.yaml").exists():
        raise UserError(f"run folder '{run_dir}' already holds a run.", f"continue it with `torchrl-pp resume {run_dir}` or pick another --run-dir")
    (run_dir / "pictures").mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    return run_dir


def net_config(cfg: RecipeConfig) -> NetConfig:
    return NetConfig(in_channels=4 if cfg.env.rgb else 1, primitives=cfg.policy.primitives,
                     embedding_size=cfg.policy.embedding, width=cfg.policy.width,
                     merge_input=cfg.policy.merge_input, window_match=cfg.policy.window_match)


def initial_weights(cfg: RecipeConfig) -> dict | None:
    """The state dict of ``train.init_model`` (None: train from scratch).

    Raises:
        UserError: the file does not load, or its nets differ in shape from the recipe's.
    """
    if not cfg.train.init_model:
        return None
    return recipe_weights(cfg, cfg.train.init_model, field="train.init_model")


def recipe_weights(cfg: RecipeConfig, path, *, field: str) -> dict:
    """The state dict of the model file ``path`` (named by the recipe's ``field``) for the recipe's nets.

    Raises:
        UserError: the file does not load, or its nets differ in shape from the recipe's.
    """
    from torchrl_pp.nets.model_io import load_model

    loaded = load_model(path)
    theirs, ours = loaded.nets.config.to_dict(), net_config(cfg).to_dict()
    differ = {k: (theirs.get(k), v) for k, v in ours.items() if theirs.get(k) != v}
    if differ.get("merge_input", ("",))[0] == "difference":
        del differ["merge_input"]  # the paper's Merge NN loads into a wider one unchanged (MergeNet)
    if differ.get("window_match", (True,))[0] is False:
        del differ["window_match"]  # a Window Match NN is added with fresh weights (PickPlaceNets.load_state_dict)
    if differ:
        said = ", ".join(f"{k} {a} (recipe: {b})" for k, (a, b) in differ.items())
        raise UserError(f"{field} '{path}' has other nets: {said}.",
                        f"set policy.width / primitives / embedding and env.rgb to the model's, or drop {field}")
    return loaded.nets.state_dict()


def lock_run_dir(run_dir: Path):
    """Hold an exclusive lock on the run folder for this process's lifetime (two writers corrupt a run)."""
    import fcntl

    f = open(run_dir / ".lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        raise UserError(f"run folder '{run_dir}' is in use by another process ({f.read().strip() or 'unknown pid'}).",
                        "wait for it to finish or stop it, then resume")
    import os

    f.seek(0)
    f.truncate()
    f.write(f"pid {os.getpid()}")
    f.flush()
    return f


def holds_run_dir(lock, run_dir: Path, *, say=None) -> bool:
    """Whether ``lock`` (from :func:`lock_run_dir`) is still the lock of the folder at ``run_dir``.

    A lock holds a file, not a path: if the folder is deleted (and perhaps made again by a new
    run of the same name) while this process stops, its last checkpoint must not go there.
    ``say``, if given, is called with a one-line message when the answer is no.
    """
    import os

    try:
        here = os.stat(Path(run_dir) / ".lock")
    except FileNotFoundError:
        here = None
    mine = os.fstat(lock.fileno())
    held = here is not None and (here.st_ino, here.st_dev) == (mine.st_ino, mine.st_dev)
    if not held and say is not None:
        say(f"run folder '{run_dir}' was removed or replaced: no final checkpoint written")
    return held


def check_run_dir(lock, run_dir: Path) -> None:
    """Raise a :class:`UserError` unless ``lock`` still holds the folder at ``run_dir`` (:func:`holds_run_dir`)."""
    if not holds_run_dir(lock, run_dir):
        raise UserError(f"run folder '{run_dir}' was removed or replaced while this run used it; "
                        "nothing more is written there.", "start the run again")


# --- environment ----------------------------------------------------------------------------------


def curriculum_stages(cfg: RecipeConfig) -> list[Stage]:
    return [Stage(s.until_actions, s.num_objects, s.object_set) for s in cfg.stages()]


def make_env(cfg_dict: dict, *, seed: int, start_actions: int = 0, share: float = 1.0, threads: int = 0,
             run_actions: SharedActionCount | None = None):
    """One SAPIEN env with the recipe's curriculum; module-level so worker processes can pickle it.
    ``run_actions``: the run's stored-action count the curriculum follows (:class:`CurriculumTransform`)."""
    from torchrl.envs import TransformedEnv

    if threads:  # in a collector process: the policy's inference shares the cores with the learner
        torch.set_num_threads(threads)

    from torchrl_pp.envs import PickPlaceEnv

    cfg = config_from_dict(cfg_dict)
    stages = curriculum_stages(cfg)
    env = PickPlaceEnv(object_set=cfg.env.object_set, noise=cfg.env.noise, rgb=cfg.env.rgb,
                       max_failed_grasps=cfg.env.max_failed_grasps, respawn_every=cfg.env.respawn_every, num_objects=stages[0].num_objects,
                       oracle_grasp_spread=cfg.exploration.bootstrap_grasp_spread, seed=seed)
    return TransformedEnv(env, CurriculumTransform(stages, start_actions=start_actions, share=share,
                                                   run_actions=run_actions))


def make_collector(cfg: RecipeConfig, policy, *, start_actions: int, seed: int,
                   run_actions: SharedActionCount | None = None):
    """A TorchRL ``Collector``: in-process (``sync``), processes (``multi_sync``/``multi_async``) or Ray.
    ``run_actions``: the run's stored actions, which the envs' curriculum follows (in-process and process
    backends; Ray actors, which may run on other machines, count their own steps)."""
    from torchrl.collectors import Collector

    remaining = cfg.collect.total_actions - start_actions
    workers = max(1, cfg.collect.workers)
    frames = max(cfg.collect.actions_per_batch, workers)
    frames -= frames % workers
    cfg_dict = cfg.to_dict()
    backend = cfg.collect.backend
    if backend == "sync":
        env = make_env(cfg_dict, seed=seed, start_actions=start_actions, run_actions=run_actions)
        return Collector(env, policy, frames_per_batch=frames, total_frames=remaining, auto_register_policy_transforms=False)
    shared = run_actions if backend in ("multi_sync", "multi_async") else None
    fns = [functools.partial(make_env, cfg_dict, seed=seed + 1000 * i, start_actions=start_actions, share=1 / workers,
                             threads=cfg.run.worker_threads, run_actions=shared)
           for i in range(workers)]
    if backend in ("multi_sync", "multi_async"):
        # Policy weights travel to the workers as shared-memory tensors; passing them as file
        # descriptors trips CPython's fds_to_keep bug (python/cpython#87706) under spawn.
        torch.multiprocessing.set_sharing_strategy("file_system")
        # atomic: a worker copies new weights between two policy calls (at update_policy_weights_),
        # instead of reading the learner's tensors while an optimiser step writes them
        from torchrl.weight_update import SharedMemWeightSyncScheme

        return Collector(fns, policy, backend="process", num_collectors=workers, sync=backend == "multi_sync",
                         frames_per_batch=frames, total_frames=remaining, auto_register_policy_transforms=False,
                         weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)})
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise UserError("collect.backend=ray needs Ray.", "pip install 'torchrl-pp[ray]'")
        # Ray's default actor asks for a fifth of a GPU, which a CPU-only node never has.
        remote = {"num_cpus": 1, "num_gpus": cfg.collect.ray_gpus_per_worker, "memory": 2 * 1024**3}
        init = {"address": cfg.collect.ray_address} if cfg.collect.ray_address else {}
        return Collector(fns, policy, backend="ray", num_collectors=workers, frames_per_batch=frames,
                         total_frames=remaining, remote_configs=remote, ray_init_config=init)
    raise UserError(f"unknown collect.backend '{backend}'.", "use sync, multi_sync, multi_async or ray")


# --- logging ---------------------------------------------------------------------------------------


def make_logger(cfg: RecipeConfig, run_dir: Path, run_id: str):
    backend = cfg.logger.backend
    if backend == "none":
        return None
    if backend == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name=run_dir.name, log_dir=str(run_dir / "logs"))
    if backend == "wandb":
        import os

        from torchrl.record.loggers import WandbLogger

        os.environ.setdefault("WANDB_SILENT", "true")
        if cfg.logger.mode not in ("offline", "online"):
            raise UserError(f"unknown logger.mode '{cfg.logger.mode}'.", "use offline or online")
        return WandbLogger(exp_name=run_dir.name, offline=cfg.logger.mode == "offline", save_dir=str(run_dir),
                           project=cfg.logger.project, id=run_id, resume="allow", log_env_packages=False)
    raise UserError(f"unknown logger.backend '{backend}'.", "use wandb, csv or none")


def log_picture(logger, run_dir: Path, name: str, image, step: int) -> Path:
    """Save an RGB uint8 picture in the run folder and hand it to the logger (wandb: an Image)."""
    import cv2

    path = run_dir / "pictures" / f"{name}-{step:07d}.png"
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if logger is not None and type(logger).__name__ == "WandbLogger":
        import wandb

        logger.experiment.log({name: wandb.Image(image), "actions": step})
    return path


# --- run state ---------------------------------------------------------------------------------------


class RunState:
    """Counters that a checkpoint restores (actions, gradient steps, wall time, run id)."""

    def __init__(self, run_id: str):
        self.actions = 0
        self.updates = 0
        self.offline_updates = 0  # of train.offline_updates, after collection
        self.wall_time = 0.0
        self.run_id = run_id

    def state_dict(self):
        return dict(vars(self))

    def load_state_dict(self, state):
        vars(self).update(state)


# --- the loop -------------------------------------------------------------------------------------------


def train(cfg: RecipeConfig, *, run_dir=None, evaluate: bool = True, _resume: bool = False) -> Path:
    """Run a recipe: collect with SAPIEN, train off-policy, checkpoint, evaluate.

    Args:
        cfg: the resolved recipe (:func:`torchrl_pp.config.recipe.load_recipe`).
        run_dir: the run folder (default ``out_dir/name-<timestamp>``).
        evaluate: run the final evaluation table.

    Returns:
        the run folder.
    """
    from torchrl_pp.data.buffer import TransitionStore

    # 1. run folder --------------------------------------------------------------------------
    check_run_config(cfg)  # before a folder exists
    # A resumed run restores its own weights, unless it stopped before its first checkpoint.
    restores = _resume and any((Path(run_dir) / "checkpoints").glob("*"))
    initial = None if restores else initial_weights(cfg)
    run_dir = Path(run_dir) if _resume else make_run_dir(cfg, run_dir)
    lock = lock_run_dir(run_dir)  # released when the process ends
    torch.manual_seed(cfg.run.seed)
    if cfg.run.threads:
        torch.set_num_threads(cfg.run.threads)
    state = RunState(run_id=f"{run_dir.name}".replace(".", "-"))

    # 2. nets, loss, optimiser, policy ------------------------------------------------------
    learner = make_learner(cfg, initial)
    # The collectors act with their own copy in eval mode (BatchNorm statistics, no dropout);
    # it gets the learner's weights after every training phase.
    policy_nets = copy.deepcopy(learner.nets).eval()
    model_policy, policy = make_exploration(cfg, policy_nets)

    # 3. transition store and the sampler of the paper's sample types -------------------------
    store = TransitionStore(run_dir / "buffer", capacity=cfg.collect.buffer_size)
    run = TrainingRun(cfg, run_dir=run_dir, lock=lock, state=state, learner=learner, policy=policy,
                      model_policy=model_policy, policy_nets=policy_nets, store=store,
                      sampler=make_training_sampler(cfg, store.buffer))
    # checkpoints (restored on a resume), the logger, the selector of the best checkpoint
    run.runner = restore_checkpoint(run, restores=restores)
    run.logger = make_logger(cfg, run_dir, state.run_id)
    run.selector = make_selector(cfg, run_dir, learner.nets, initial)

    # 4. collector, learner, checkpoints (5a-5d) ------------------------------------------------------
    if state.actions >= cfg.collect.total_actions:
        print(f"run {run_dir} already collected {state.actions} actions (collect.total_actions={cfg.collect.total_actions})")
    else:
        collect_and_learn(run)
    finish_selection(run)

    # 5e. offline phase: more gradient steps on everything collected ---------------------------
    if state.actions >= cfg.collect.total_actions and state.offline_updates < cfg.train.offline_updates:
        run_offline_phase(cfg, run_dir=run_dir, nets=learner.nets, loss_fn=learner.loss_fn, optim=learner.optim,
                          sampler=run.sampler, store=store, state=state, runner=run.runner, logger=run.logger,
                          lock=lock, ema=learner.ema)

    # 6. evaluation ------------------------------------------------------------------------------------
    if evaluate and state.actions >= cfg.collect.total_actions and state.offline_updates >= cfg.train.offline_updates:
        final_evaluation(cfg, run_dir, run.logger)
    if run.logger is not None and hasattr(run.logger, "experiment") and type(run.logger).__name__ == "WandbLogger":
        run.logger.experiment.finish()
    print(f"run folder: {run_dir}")
    return run_dir


@dataclass
class Learner:
    """What trains: the nets, their training graph, the loss, the optimiser and the weight average (or ``None``)."""

    nets: PickPlaceNets
    graph: object
    loss_fn: object
    optim: torch.optim.Optimizer
    ema: object = None


@dataclass
class TrainingRun:
    """What the steps of :func:`train` hand on to each other: the recipe, the run folder and its lock, the
    counters, the learner, the collectors' policy (and the model's policy behind it, and its nets), the
    transition store and its sampler, the checkpointer, the logger and the checkpoint selector (or ``None``)."""

    cfg: RecipeConfig
    run_dir: Path
    lock: object
    state: RunState
    learner: Learner
    policy: PickPlaceExploration
    model_policy: object
    policy_nets: PickPlaceNets
    store: object
    sampler: object
    runner: object = None
    logger: object = None
    selector: object = None
    run_actions: object = None  # the stored-action count the collectors' curriculum follows (SharedActionCount)


def make_learner(cfg: RecipeConfig, initial: dict | None = None) -> Learner:
    """The recipe's nets (with the ``initial`` weights, if any), their training graph, loss, optimiser and
    weight average (``train.ema_decay``: the weights written, selected and evaluated are an average)."""
    from torchrl_pp.objectives.loss import PickPlaceLoss

    nets = PickPlaceNets(net_config(cfg))
    if initial is not None:
        nets.load_state_dict(initial)
    graph = make_training_graph(nets)
    loss_fn = PickPlaceLoss(graph, grasp_weight=cfg.train.grasp_weight, place_weight=cfg.train.place_weight,
                            merge_weight=cfg.train.merge_weight, match_weight=cfg.train.match_weight)
    optim = make_optimizer(cfg, nets)
    return Learner(nets, graph, loss_fn, optim, make_weight_average(nets, decay=cfg.train.ema_decay))


def restore_checkpoint(run: TrainingRun, *, restores: bool):
    """The run's checkpointer (nets, optimiser, schedule, counters, sampler, RNG, weight average); ``restores``:
    the last checkpoint restored. Transitions stored after it count as collected too, and the collectors' nets
    get the learner's weights."""
    from torchrl.checkpoint import Checkpoint, GlobalRNGState, RunCheckpointer

    cfg, state, policy, learner = run.cfg, run.state, run.policy, run.learner
    ema = learner.ema
    checkpoint = Checkpoint(nets=learner.nets, optimizer=OptimizerState(learner.optim), exploration=policy,
                            run_state=state, sampler=run.sampler, rng=GlobalRNGState(),
                            **({"ema": ema} if ema is not None else {}))
    ckpt_dir = run.run_dir / "checkpoints"
    runner = RunCheckpointer(checkpoint, directory=ckpt_dir, interval=max(1, cfg.checkpoint.every_actions),
                             keep_last=cfg.checkpoint.keep_last, optional=("logger", "replay_buffer", "ema"),
                             resume_path=ckpt_dir if restores else None)
    if restores and runner.resume_path is not None:
        runner.restore()
        drop_mismatched_optimizer_state(learner.optim)
    # Transitions written after the last checkpoint are on disk too: count them as collected.
    if len(run.store) > state.actions:
        policy.step(len(run.store) - state.actions)
        state.actions = len(run.store)
    run.policy_nets.load_state_dict(learner.nets.state_dict())
    return runner


def make_selector(cfg: RecipeConfig, run_dir: Path, nets: PickPlaceNets, initial: dict | None):
    """The selector of the best checkpoint (``checkpoint.select_placements``; ``None``: off). A run that starts
    from a model (``initial``) scores it first: ``best_model.pt`` is never worse on these scenes."""
    if cfg.checkpoint.select_placements <= 0:
        return None
    from torchrl_pp.training.model_selection import BestModelSelector

    selector = BestModelSelector(cfg, run_dir, placements=cfg.checkpoint.select_placements)
    if initial is not None and 0 not in selector.scored:
        selector(nets, step=0)
    return selector


def finish_selection(run: TrainingRun) -> None:
    """After collection: the final weights compete too (once), and the selector closes."""
    cfg, state, selector = run.cfg, run.state, run.selector
    if selector is None:
        return
    if (state.actions >= max(cfg.collect.total_actions, cfg.checkpoint.select_after_actions)
            and state.actions not in selector.scored):
        selector(served(run.learner.nets, run.learner.ema), step=state.actions)
    selector.close()


@dataclass
class CollectionProgress:
    """The collection loop's own counts (not checkpointed): recent grasp outcomes, the last loss, the next
    picture's action count, throughput clocks, and ``t_wall``, up to which ``state.wall_time`` is counted."""

    done_before: int
    next_picture: int
    t0: float
    t_wall: float
    recent: deque = field(default_factory=lambda: deque(maxlen=200))
    last_loss: float = float("nan")
    samples_trained: int = 0
    disk_checked: bool = False


def collect_and_learn(run: TrainingRun) -> None:
    """Collect until ``collect.total_actions`` with a (restarting) TorchRL collector, store every batch,
    train on the paper's sample types after each, send the weights back, log and checkpoint; a stop signal
    or a crash checkpoints what was reached (5a-5d of :func:`train`)."""
    from torchrl.checkpoint import StopOnSignal
    from tqdm import tqdm

    cfg, state = run.cfg, run.state
    collector = make_restarting_collector(run)
    now = time.time()
    progress = CollectionProgress(done_before=state.actions, t0=now, t_wall=now,  # state.wall_time holds the time up to here
                                  next_picture=(state.actions // cfg.logger.picture_every + 1) * cfg.logger.picture_every)
    bar = tqdm(total=cfg.collect.total_actions, initial=state.actions, unit="act", dynamic_ncols=True,
               desc=f"train {cfg.run.name}")
    try:
        with StopOnSignal() as stop:
            for batch in collector:
                check_run_dir(run.lock, run.run_dir)
                batch = store_batch(run, batch, progress)  # 5a
                if batch is None:
                    break
                # 5b. learn on the paper's sample types
                loss_td = None
                if len(run.store) >= cfg.train.min_transitions:
                    loss_td, progress.last_loss = learn_after_batch(cfg, run.learner, run.sampler, state)
                    progress.samples_trained += cfg.train.updates_per_batch * cfg.train.batch_size
                # 5c. new weights (and the schedule's state) to the collectors
                run.policy_nets.load_state_dict(run.learner.nets.state_dict())
                collector.update_policy_weights_()
                # 5d. log and checkpoint
                log_batch(run, batch, loss_td, progress, bar)
                checkpoint_batch(run, progress)
                if stop.requested:
                    print("\nstop requested: checkpointing; `torchrl-pp resume` continues")
                    break
                if state.actions >= cfg.collect.total_actions:
                    break
    finally:
        bar.close()
        collector.shutdown()
        state.wall_time += time.time() - progress.t_wall
        if holds_run_dir(run.lock, run.run_dir, say=tqdm.write):  # a folder deleted under the run gets nothing
            run.runner.save(state.actions, force=True)
            _save_model(run.run_dir, served(run.learner.nets, run.learner.ema), cfg, state)
            run.store.flush()


def make_restarting_collector(run: TrainingRun) -> RestartingCollector:
    """The run's collector, remade on a failure (``collect.max_restarts``): a new one continues from the run's
    current count, with a fresh seed per restart; every restart is said and logged."""
    from tqdm import tqdm

    cfg, state, logger = run.cfg, run.state, run.logger
    if run.run_actions is None:
        run.run_actions = SharedActionCount(run.run_dir / ACTION_COUNT_FILE)
    run_actions = run.run_actions
    run_actions.fill_(state.actions)

    def on_restart(err, count):
        tqdm.write(f"collector failed ({type(err).__name__}: {str(err)[:200]}); restart {count}, "
                   f"continuing from action {state.actions}")
        if logger is not None:
            logger.log_scalar("collector_restarts", float(count), step=state.actions)

    collector = RestartingCollector(
        lambda: make_collector(cfg, run.policy, start_actions=state.actions, run_actions=run_actions,
                               seed=cfg.run.seed + state.actions + 7919 * collector.restarts),
        max_restarts=cfg.collect.max_restarts, on_restart=on_restart)
    return collector


def store_batch(run: TrainingRun, batch, progress: CollectionProgress):
    """5a. Store a collected batch (memmapped on disk as soon as ``extend`` returns), step the schedule and the
    counts; returns the batch as stored, ``None`` when nothing is left to collect. The collector rounds its
    total up to whole batches: the run keeps exactly ``collect.total_actions``."""
    from tqdm import tqdm

    cfg, state = run.cfg, run.state
    batch = batch.reshape(-1)[: max(0, cfg.collect.total_actions - state.actions)]
    n = batch.numel()
    if n == 0:
        return None
    run.store.extend(batch)
    if not progress.disk_checked:  # the first extend tells a transition's size
        progress.disk_checked = True
        warn_if_disk_short(run.store, total_actions=cfg.collect.total_actions, say=tqdm.write)
    run.policy.step(n)
    state.actions += n
    if run.run_actions is not None:  # the collectors' curriculum follows the stored actions
        run.run_actions.fill_(state.actions)
    success = batch["next", K.GRASP_SUCCESS].float().reshape(-1)
    progress.recent.extend(success.tolist())
    return batch


def log_batch(run: TrainingRun, batch, loss_td, progress: CollectionProgress, bar) -> None:
    """5d. A batch's metrics to the logger and ``metrics.jsonl`` (a logger-independent history), the pictures
    every ``logger.picture_every`` actions, and the progress bar."""
    cfg, state, policy = run.cfg, run.state, run.policy
    elapsed = max(time.time() - progress.t0, 1e-6)
    metrics = {
        "grasp_success": sum(progress.recent) / max(1, len(progress.recent)),
        "epsilon": float(policy.eps),
        "curriculum_stage": float(_stage_index(cfg, state.actions)),
        "actions_per_s": (state.actions - progress.done_before) / elapsed,
        "train_samples_per_s": progress.samples_trained / elapsed,
        "buffer": float(len(run.store)),
        "lr": float(run.learner.optim.param_groups[0]["lr"]),
        **batch_metrics(batch, loss_td),
    }
    if run.logger is not None:
        for k, v in metrics.items():
            run.logger.log_scalar(k, v, step=state.actions)
    with open(run.run_dir / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"actions": state.actions, **metrics}) + "\n")
    if state.actions >= progress.next_picture:
        _log_pictures(run.logger, run.run_dir, run.model_policy, batch, state.actions)
        progress.next_picture += cfg.logger.picture_every
    bar.update(batch.numel())
    bar.set_postfix(phase=policy.phase, grasp=f"{metrics['grasp_success']:.2f}",
                    loss=f"{progress.last_loss:.3f}", eps=f"{float(policy.eps):.2f}")


def checkpoint_batch(run: TrainingRun, progress: CollectionProgress) -> None:
    """5d. Count the wall time, checkpoint when one is due (``checkpoint.every_actions``), and then write the
    model file and score the checkpoint for selection (the last checkpoint is not the best one)."""
    cfg, state, nets, ema = run.cfg, run.state, run.learner.nets, run.learner.ema
    state.wall_time, progress.t_wall = state.wall_time + time.time() - progress.t_wall, time.time()
    keep_milestone_models(run.run_dir, served(nets, ema), cfg, state)
    if run.runner.save(state.actions) is None:
        return
    _save_model(run.run_dir, served(nets, ema), cfg, state)
    if run.selector is not None and state.actions >= cfg.checkpoint.select_after_actions:
        mm = run.selector(served(nets, ema), step=state.actions)
        if run.logger is not None and math.isfinite(mm):
            run.logger.log_scalar("selection_translation_mm", mm, step=state.actions)


def learn_after_batch(cfg: RecipeConfig, learner: Learner, sampler, state: RunState):
    """One training phase: ``train.updates_per_batch`` gradient steps at the schedule's learning rate, then
    confident learning once it is due. Returns the last step's loss terms and total."""
    learner.nets.train()
    set_learning_rate(learner.optim, learning_rate_at(cfg, state.actions))
    for _ in range(cfg.train.updates_per_batch):
        loss_td, total = gradient_step(learner.loss_fn, learner.optim, sampler, state, ema=learner.ema)
    if cfg.train.confident_after_updates and state.updates >= cfg.train.confident_after_updates:
        sampler.apply_confident_learning(learner.graph, threshold=cfg.train.confident_threshold)
    return loss_td, total


def batch_metrics(batch, loss_td) -> dict:
    """A collected batch's mean placement error (where it has one) and the last step's scalar loss terms."""
    out = {}
    err = batch["next", K.PLACE_ERROR_MM].reshape(-1)
    err = err[torch.isfinite(err)]
    if err.numel():
        out["place_error_mm"] = float(err.mean())
    if loss_td is not None:
        for k, v in loss_td.items():
            if isinstance(k, str) and v.numel() == 1:
                out[k] = float(v.detach())
    return out


def make_exploration(cfg: RecipeConfig, policy_nets: PickPlaceNets):
    """The collectors' policy: the model's (sampling, the recipe's inference sizes) behind the recipe's
    bootstrap, epsilon-sample and epsilon-greedy schedule. Returns ``(model_policy, exploration)``."""
    from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions

    model_policy = PickPlacePolicy(policy_nets, options=PolicyOptions.from_recipe(cfg.policy, selection="sample"),
                                   generator=torch.Generator().manual_seed(cfg.run.seed))
    if cfg.exploration.bootstrap_grasp not in ("oracle", "random"):
        raise UserError(f"unknown exploration.bootstrap_grasp '{cfg.exploration.bootstrap_grasp}'.", "use oracle or random")
    # the paper's "given grasping policy": in simulation, the oracle's grasps
    grasp_from = (K.ORACLE_GRASP_POSE, K.ORACLE_GRASP_PRIMITIVE) if cfg.exploration.bootstrap_grasp == "oracle" else None
    bootstrap = RandomPickPlacePolicy(primitives=cfg.policy.primitives, grasp_from=grasp_from, seed=cfg.run.seed,
                                      grasp_from_share=cfg.exploration.bootstrap_grasp_share,
                                      info_keys=model_policy.info_keys)
    policy = PickPlaceExploration(model_policy, bootstrap, bootstrap_actions=cfg.exploration.bootstrap_actions,
                                  eps_start=cfg.exploration.eps_start, eps_end=cfg.exploration.eps_end,
                                  eps_decay_actions=cfg.exploration.eps_decay_actions,
                                  greedy_after=cfg.exploration.greedy_after, seed=cfg.run.seed)
    return model_policy, policy


def run_offline_phase(cfg: RecipeConfig, *, run_dir: Path, nets, loss_fn, optim, sampler, store, state: RunState,
                      runner, logger, lock, ema=None) -> None:
    """The offline phase (ours): its start (the selected model, or ``train.offline_from``), its sample mix,
    half turns and seed, its selector, then :func:`train_offline`."""
    if len(store) < cfg.train.min_transitions:
        raise UserError(f"the buffer holds {len(store)} transitions, fewer than train.min_transitions.",
                        "collect more (raise collect.total_actions) before an offline phase")
    start = start_offline_from_selected(cfg, run_dir, nets=nets, optim=optim, ema=ema) if state.offline_updates == 0 else None
    if start is not None:
        print(f"offline phase: from {start}" + ("" if cfg.train.offline_from else ", the selected model"))
    if cfg.train.offline_nets:
        print(f"offline phase: training {', '.join(cfg.train.offline_nets)} only; the other nets stay as they are")
    if cfg.train.offline_sample_mix:
        sampler.set_mix(cfg.train.offline_sample_mix)
    if cfg.train.offline_half_turn != -1:  # also on a resume: the transforms are built with train.half_turn
        sampler.set_half_turn(cfg.train.offline_half_turn)
    if state.offline_updates == 0 and cfg.train.offline_seed >= 0:  # a resumed phase keeps its restored streams
        sampler.reseed(cfg.train.offline_seed)
        torch.manual_seed(cfg.train.offline_seed)
        print(f"offline phase: draws reseeded with train.offline_seed={cfg.train.offline_seed}")
    offline_selector = None
    if cfg.checkpoint.offline_select_every > 0:
        from torchrl_pp.training.model_selection import BEST_OFFLINE_MODEL_FILE, BestModelSelector

        offline_selector = BestModelSelector(cfg, run_dir, placements=cfg.checkpoint.select_placements,
                                             model_file=BEST_OFFLINE_MODEL_FILE,
                                             log_file="offline_selection.jsonl", step_key="offline_updates")
    try:
        train_offline(cfg, run_dir=run_dir, nets=nets, loss_fn=loss_fn, optim=optim, sampler=sampler,
                      state=state, runner=runner, logger=logger, lock=lock, ema=ema, selector=offline_selector)
    finally:
        if offline_selector is not None:
            offline_selector.close()


def final_evaluation(cfg: RecipeConfig, run_dir: Path, logger) -> dict:
    """The recipe's evaluation table of the run's model (:func:`final_model_path`), printed and returned; with
    ``eval.reference_model``, that model measured in the same profile too, and both models' Merge NN gain."""
    from torchrl_pp.eval.suite import evaluate_model

    model_path = final_model_path(cfg, run_dir)
    print(f"evaluating {model_path}")
    report = evaluate_model(model_path, episodes=cfg.eval.episodes, baselines=cfg.eval.baselines,
                            out_dir=run_dir / "eval", logger=logger, experiments=list(cfg.eval.experiments),
                            clutter=cfg.eval.clutter, objects=cfg.env.object_set, progress=None)  # a bar on a terminal
    print(report["markdown"])
    if cfg.eval.reference_model:
        reference_evaluation(cfg, run_dir, report)
    return report


def reference_evaluation(cfg: RecipeConfig, run_dir: Path, report: dict) -> dict:
    """``eval.reference_model`` in the run's profile (the default and the separated system, isolation, the run's
    objects and placements), written to ``RUN/eval/reference``; prints and writes (``RUN/eval/merge_gain.md``)
    both models' Merge NN gain. Returns the reference's report."""
    from torchrl_pp.eval.merge_gain import merge_gain, merge_gain_table
    from torchrl_pp.eval.suite import evaluate_model, next_steps
    from torchrl_pp.nets.model_io import load_model

    path = resolve_reference_model(cfg.eval.reference_model)
    prof = report["results"]["profile"]
    print(f"evaluating {cfg.eval.reference_model} in profile '{prof.get('name', 'custom')}' beside the run's model")
    ref = evaluate_model(path, prof, episodes=cfg.eval.episodes, baselines=("separated",), experiments=["placement"],
                         clutter=False, objects=cfg.env.object_set, out_dir=run_dir / "eval" / "reference",
                         threads=len(os.sched_getaffinity(0)), progress=None)
    rows = [(f"this run ({run_dir.name})", int(load_model(final_model_path(cfg, run_dir)).info.get("actions", 0)) or None,
             report["results"]),
            (cfg.eval.reference_model, int(load_model(path).info.get("actions", 0)) or None, ref["results"])]
    gain = merge_gain(report["results"], cfg.env.object_set)
    shows = ("This run's model placed too few objects to compare its systems." if gain is None else
             "This run's model shows the gain too." if gain[0] > 1 else
             "This run's model does not show the gain yet: the Merge NN needs more data than a short run collects "
             "(docs/results/data-curve has the paper's system's figures against actions).")
    md = (f"## The Merge NN's gain, profile `{prof.get('name', 'custom')}`\n\n"
          "The default system (N proposals merged) against the separated one (N = 1), trained objects in isolation, "
          f"the same scenes for both models (paper: 2.7 against 12.9 mm, 4.8×). {shows}\n\n"
          + merge_gain_table(rows, objects=cfg.env.object_set) + "\n\n" + next_steps() + "\n")
    (run_dir / "eval" / "merge_gain.md").write_text(md)
    print(md)
    return ref


def resolve_reference_model(name: str) -> Path:
    """``eval.reference_model`` as a file: as given, else a shipped model of that name (``models/general.pt`` from
    any folder, through ``models/manifest.yaml``)."""
    from torchrl_pp.nets.model_manifest import load_manifest

    path = Path(name)
    if path.is_file():
        return path
    try:
        shipped = {f"models/{m['file']}": Path(m["path"]) for m in load_manifest()}
    except UserError:
        shipped = {}
    found = shipped.get(name) or shipped.get(f"models/{path.name}")
    if found is None or not found.is_file():
        raise UserError(f"eval.reference_model '{name}' is not a model file or a shipped model.",
                        "give a model file such as models/general.pt (`torchrl-pp models` lists them), or '' for none")
    return found


def final_model_path(cfg: RecipeConfig, run_dir: Path) -> Path:
    """The model a run's final evaluation takes: the selected one when ``checkpoint.select_placements``
    found one, else the last weights (measured on the paper runs: selected checkpoints placed at
    6.1-6.7 mm, the last ones at 10.8-12.9 mm); after an offline phase, which trains the selected
    model on, its result."""
    best = Path(run_dir) / BEST_MODEL_FILE
    if cfg.train.offline_updates > 0:  # the offline phase trained the selected model on: its result
        from torchrl_pp.training.model_selection import BEST_OFFLINE_MODEL_FILE

        best_offline = Path(run_dir) / BEST_OFFLINE_MODEL_FILE
        return best_offline if cfg.checkpoint.offline_select_every > 0 and best_offline.is_file() else Path(run_dir) / MODEL_FILE
    return best if cfg.checkpoint.select_placements > 0 and best.is_file() else Path(run_dir) / MODEL_FILE


def check_run_config(cfg: RecipeConfig) -> None:
    """One-line errors for what the recipe loader cannot see: a bad mix, jiggle range, averaging
    decay or offline selection (before a run folder exists or a resume rewrites its config)."""
    make_training_sampler(cfg, None)
    if cfg.checkpoint.select_measure not in ("image", "truth"):
        raise UserError(f"checkpoint.select_measure must be image or truth, got {cfg.checkpoint.select_measure!r}.",
                        "use image (what a real cell can measure) or truth (the simulator's poses)")
    check_offline_selection(cfg)
    check_offline_nets(cfg)
    if cfg.eval.reference_model:
        resolve_reference_model(cfg.eval.reference_model)
    make_weight_average(torch.nn.Identity(), decay=cfg.train.ema_decay)


def check_offline_selection(cfg: RecipeConfig) -> None:
    """A one-line error for an offline selection the run cannot do (before a folder exists)."""
    every = cfg.checkpoint.offline_select_every
    if every < 0:
        raise UserError(f"checkpoint.offline_select_every must be >= 0, got {every}.", "use 0 (off) or a step count")
    if every and cfg.checkpoint.select_placements <= 0:
        raise UserError("checkpoint.offline_select_every needs placements to score, and checkpoint.select_placements is 0.",
                        "set checkpoint.select_placements, e.g. 18")
    if every and every % max(1, cfg.train.offline_checkpoint_every):
        raise UserError(f"checkpoint.offline_select_every={every} is not a multiple of "
                        f"train.offline_checkpoint_every={cfg.train.offline_checkpoint_every}.",
                        "score at checkpoints: make it a multiple")


def start_offline_from_selected(cfg: RecipeConfig, run_dir: Path, *, nets, optim, ema=None) -> Path | None:
    """Before the first offline step: train the selected model (``best_model.pt``), not the last weights.

    With checkpoint selection on, the collection's last weights are seldom its best ones
    (model_selection), so the offline phase starts from the model the run would otherwise ship,
    with a fresh Adam state (its moments belong to the weights it left). ``train.offline_from``
    names another model file to start from instead. Returns the file it started from (``None``:
    the last weights).
    """
    from torchrl_pp.nets.model_io import load_model

    if cfg.train.offline_from:
        best = Path(cfg.train.offline_from)
        weights = recipe_weights(cfg, best, field="train.offline_from")
    else:
        best = Path(run_dir) / BEST_MODEL_FILE
        if cfg.checkpoint.select_placements <= 0 or not best.is_file():
            return None
        weights = load_model(best).nets.state_dict()
    nets.load_state_dict(weights)
    if ema is not None:
        ema.module.load_state_dict(weights)
    optim.state.clear()
    return best


OFFLINE_NETS = ("grasp", "place", "merge", "match")


def offline_train_mode(nets, trainable=()) -> None:
    """``nets.train()`` for an offline step; with ``trainable`` (``train.offline_nets``) the other
    nets stay in eval mode (BatchNorm statistics and Dropout as they serve) and without gradients,
    so their weights leave the phase bitwise as they came (Adam skips parameters without a gradient).

    Examples:
        >>> from torchrl_pp.nets import NetConfig, PickPlaceNets
        >>> nets = PickPlaceNets(NetConfig(width=0.25, window_match=True))
        >>> offline_train_mode(nets, ["match"])
        >>> nets.match.training, nets.merge.training, any(p.requires_grad for p in nets.grasp.parameters())
        (True, False, False)
    """
    nets.train()
    if not trainable:
        return
    for name in OFFLINE_NETS:
        net = getattr(nets, name, None)
        if net is not None and name not in trainable:
            net.eval()
            net.requires_grad_(False)


def check_offline_nets(cfg: RecipeConfig) -> None:
    """One-line errors for ``train.offline_nets`` and ``train.offline_from`` (before a run folder exists)."""
    names = list(cfg.train.offline_nets or [])
    bad = [n for n in names if n not in OFFLINE_NETS]
    if bad:
        raise UserError(f"train.offline_nets names unknown nets {bad}.", f"choose from {', '.join(OFFLINE_NETS)}, or [] for all")
    if "match" in names and not cfg.policy.window_match:
        raise UserError("train.offline_nets has match, but the recipe's nets have no Window Match NN.",
                        "add policy.window_match=true, or leave match out")
    if cfg.train.offline_from:  # a missing file or other nets fail now, not after the collection
        recipe_weights(cfg, cfg.train.offline_from, field="train.offline_from")


def make_optimizer(cfg: RecipeConfig, nets: PickPlaceNets) -> torch.optim.Adam:
    """Adam over the nets; a Window Match NN's parameters come in a second group, so that a
    checkpoint saved without that net restores into it (:class:`OptimizerState`)."""
    core = [p for name, p in nets.named_parameters() if not name.startswith("match.")]
    match = [p for name, p in nets.named_parameters() if name.startswith("match.")]
    groups = [{"params": core}] + ([{"params": match}] if match else [])
    return torch.optim.Adam(groups, lr=cfg.train.lr, weight_decay=cfg.train.weight_decay)


class OptimizerState:
    """The optimiser as a checkpoint component: a saved state with fewer parameter groups
    restores the groups it has, and the later ones (a Window Match NN added on resume) start fresh.

    Examples:
        >>> import torch
        >>> a, b = torch.nn.Linear(2, 1), torch.nn.Linear(2, 1)
        >>> saved = torch.optim.Adam(a.parameters()).state_dict()
        >>> grown = torch.optim.Adam([{"params": a.parameters()}, {"params": b.parameters()}])
        >>> OptimizerState(grown).load_state_dict(saved)
        >>> len(grown.param_groups)
        2
    """

    def __init__(self, optim: torch.optim.Optimizer):
        self.optim = optim

    def state_dict(self) -> dict:
        return self.optim.state_dict()

    def load_state_dict(self, state: dict) -> None:
        saved, groups = list(state["param_groups"]), self.optim.param_groups
        if len(saved) < len(groups):
            next_id = 1 + max((i for g in saved for i in g["params"]), default=-1)
            for g in groups[len(saved):]:
                ids = list(range(next_id, next_id + len(g["params"])))
                next_id += len(ids)
                saved.append({**{k: v for k, v in g.items() if k != "params"}, "params": ids})
            state = {**state, "param_groups": saved}
        self.optim.load_state_dict(state)


def drop_mismatched_optimizer_state(optim) -> None:
    """Forget Adam's moments of parameters whose shape changed since they were saved.

    A run resumed with a wider Merge NN input (``policy.merge_input``) restores the paper's
    weights into the wider layer (MergeNet widens them), but the moments saved for the old
    layer cannot be: that parameter starts with fresh moments, the others keep theirs.
    """
    for p in list(optim.state):
        if any(torch.is_tensor(v) and v.ndim and v.shape != p.shape for v in optim.state[p].values()):
            del optim.state[p]


def gradient_step(loss_fn, optim, sampler, state: RunState, *, ema=None):
    """One Adam step on a fresh batch of the paper's sample types; returns the loss terms and their sum."""
    loss_td = loss_fn(sampler.sample())
    total = loss_fn.total(loss_td)
    optim.zero_grad(set_to_none=True)
    total.backward()
    optim.step()
    state.updates += 1
    if ema is not None:
        ema.update()
    return loss_td, float(total.detach())


def learning_rate_at(cfg: RecipeConfig, actions: int) -> float:
    """``train.lr``, cosine-annealed to ``lr * lr_final_factor`` over the last ``lr_anneal_actions``.

    A function of the action count alone, so a resumed run continues the same schedule, and a
    run extended with a larger ``collect.total_actions`` anneals over its new end.
    """
    t = cfg.train
    if t.lr_anneal_actions <= 0:
        return t.lr
    start = cfg.collect.total_actions - t.lr_anneal_actions
    frac = min(1.0, max(0.0, (actions - start) / t.lr_anneal_actions))
    return t.lr * (t.lr_final_factor + (1.0 - t.lr_final_factor) * 0.5 * (1.0 + math.cos(math.pi * frac)))


def set_learning_rate(optim, lr: float) -> None:
    for group in optim.param_groups:
        group["lr"] = lr


def train_offline(cfg: RecipeConfig, *, run_dir: Path, nets, loss_fn, optim, sampler, state: RunState, runner,
                  logger, lock, ema: WeightAverage | None = None, selector=None) -> None:
    """``train.offline_updates`` gradient steps on the stored buffer, after collection.

    The steps are the online loop's (the same sampler of the paper's types, loss and
    optimiser); no actions are collected. Checkpoints are numbered ``actions + offline steps``,
    so a killed offline phase resumes where it stopped. The model file is rewritten at every
    checkpoint; metrics go to the logger and to ``offline_metrics.jsonl``. A run folder removed
    or replaced meanwhile (no longer held by the run's ``lock``) stops the phase and gets nothing more.
    A ``selector`` (:class:`~torchrl_pp.training.model_selection.BestModelSelector` of the phase) scores the
    model every ``checkpoint.offline_select_every`` steps and at the last one.
    """
    from torchrl.checkpoint import StopOnSignal
    from tqdm import tqdm

    every = max(1, cfg.train.offline_checkpoint_every)
    sums: dict = {}  # loss terms summed since the last report
    t0, start = time.time(), state.offline_updates
    bar = tqdm(total=cfg.train.offline_updates, initial=state.offline_updates, unit="step", dynamic_ncols=True,
               desc=f"offline {cfg.run.name}")
    set_learning_rate(optim, learning_rate_at(cfg, cfg.collect.total_actions))  # the end of the schedule

    def select():
        """Score the model if this step is one of the selector's and not scored yet."""
        k, select_every = state.offline_updates, cfg.checkpoint.offline_select_every
        if selector is None or k == 0 or k in selector.scored or (k % select_every and k != cfg.train.offline_updates):
            return
        mm = selector(served(nets, ema), step=k, info={"actions": state.actions})
        if logger is not None:
            logger.log_scalar("offline/selection_translation_mm", mm, step=state.actions + k)
        tqdm.write(f"offline step {k}: selection score {mm:.2f} mm (best {selector.best:.2f} mm)")

    try:
        scoring = time.time()
        select()  # a phase killed while scoring its step scores it on resume
        paused = time.time() - scoring  # seconds spent scoring since the last report, left out of the throughput
        offline_train_mode(nets, cfg.train.offline_nets)
        with StopOnSignal() as stop:
            while state.offline_updates < cfg.train.offline_updates:
                loss_td, _ = gradient_step(loss_fn, optim, sampler, state, ema=ema)
                state.offline_updates += 1
                for k, v in loss_td.items():
                    if isinstance(k, str) and v.numel() == 1:
                        sums[k] = sums.get(k, 0.0) + float(v.detach())
                bar.update(1)
                if state.offline_updates % every == 0 or state.offline_updates == cfg.train.offline_updates:
                    check_run_dir(lock, run_dir)  # before anything is written for this report
                    n = state.offline_updates - start  # steps since the last report
                    metrics = {k: v / n for k, v in sums.items()}
                    metrics["train_samples_per_s"] = n * cfg.train.batch_size / max(time.time() - t0 - paused, 1e-6)
                    sums = {}
                    step = state.actions + state.offline_updates
                    if logger is not None:
                        for k, v in metrics.items():
                            logger.log_scalar(f"offline/{k}", v, step=step)
                    with open(run_dir / "offline_metrics.jsonl", "a") as f:
                        f.write(json.dumps({"offline_updates": state.offline_updates, **metrics}) + "\n")
                    bar.set_postfix(merge=f"{metrics.get('loss_merge', float('nan')):.3f}",
                                    place=f"{metrics.get('loss_place', float('nan')):.3f}")
                    if cfg.train.confident_after_updates and state.updates >= cfg.train.confident_after_updates:
                        sampler.apply_confident_learning(loss_fn.training_graph, threshold=cfg.train.confident_threshold)
                    state.wall_time += time.time() - t0
                    t0, start = time.time(), state.offline_updates
                    runner.save(step, force=True)
                    _save_model(run_dir, served(nets, ema), cfg, state)
                    scoring = time.time()
                    select()  # after the checkpoint: a kill while scoring loses no steps
                    paused = time.time() - scoring
                    offline_train_mode(nets, cfg.train.offline_nets)
                if stop.requested:
                    print("\nstop requested: checkpointing; `torchrl-pp resume` continues")
                    break
    finally:
        bar.close()
        state.wall_time += time.time() - t0
        if holds_run_dir(lock, run_dir, say=tqdm.write):
            runner.save(state.actions + state.offline_updates, force=True)
            _save_model(run_dir, served(nets, ema), cfg, state)
    nets.eval()


def _stage_index(cfg: RecipeConfig, actions: int) -> int:
    from torchrl_pp.training.curriculum import stage_at

    return stage_at(curriculum_stages(cfg), actions)


def warn_if_disk_short(store, *, total_actions: int, say=print) -> bool:
    """Say so in one line when the transitions still to collect need more disk than is free.

    A memory map that cannot get a block on a full disk kills the process (SIGBUS): what was
    stored before survives and the run resumes once there is space, but it is better to know
    at the start. Returns whether the disk is short.
    """
    import shutil

    need, free = store.bytes_to_hold(total_actions), shutil.disk_usage(store.path).free
    if need <= free:
        return False
    say(f"warning: the buffer needs {need / 2**30:.1f} GiB more for collect.total_actions={total_actions} and "
        f"'{store.path}' has {free / 2**30:.1f} GiB free; the run will stop when the disk is full. "
        "Fix: free disk space (the run resumes where it stopped) or lower collect.total_actions.")
    return True


def keep_milestone_models(run_dir: Path, nets: PickPlaceNets, cfg: RecipeConfig, state: RunState) -> list[Path]:
    """``checkpoint.keep_models_at``: the model file at each milestone the run has reached and not yet kept,
    as ``milestones/model_ACTIONS.pt`` (the actions in the name are the milestone's; the file's info holds the
    run's count, the milestone or the end of the first batch past it). A resumed run never counts actions twice,
    so a milestone is written once; one the run is already more than a batch past (a milestone added on resume)
    is not written, since these nets would be mislabelled."""
    written = []
    for milestone in sorted(int(m) for m in cfg.checkpoint.keep_models_at):
        path = run_dir / MILESTONE_DIR / f"model_{milestone:06d}.pt"
        if milestone <= state.actions < milestone + cfg.collect.actions_per_batch and not path.exists():
            path.parent.mkdir(exist_ok=True)
            _save_model(run_dir, nets, cfg, state, path=path)
            written.append(path)
    return written


def _save_model(run_dir: Path, nets: PickPlaceNets, cfg: RecipeConfig, state: RunState, *,
                path: Path | None = None) -> None:
    save_model(path or run_dir / MODEL_FILE, nets, recipe=cfg.to_dict(),
               info={"actions": state.actions, "updates": state.updates, "offline_updates": state.offline_updates,
                     "wall_time_s": round(state.wall_time, 1),
                     "saved": datetime.now().isoformat(timespec="seconds")})


def _log_pictures(logger, run_dir: Path, model_policy, batch, step: int) -> None:
    """Heatmaps with proposals on the latest observation, and a before / goal / result triple."""
    from torchrl_pp.record.pictures import before_goal_result, inference_picture

    last = batch[-1]
    imgs = [last[k].float() for k in (K.GRASP_IMAGE, K.PLACE_IMAGE, K.GOAL_IMAGE)]
    keep, selection, exploration = model_policy.keep_maps, model_policy.selection, model_policy.exploration
    model_policy.keep_maps, model_policy.selection, model_policy.exploration = True, "greedy", None
    try:
        plan = model_policy.plan(*imgs)
    finally:
        model_policy.keep_maps, model_policy.selection, model_policy.exploration = keep, selection, exploration
    log_picture(logger, run_dir, "heatmaps", inference_picture(plan, *imgs, policy=model_policy), step)
    log_picture(logger, run_dir, "before_goal_result",
                before_goal_result(last[K.PLACE_IMAGE], last[K.GOAL_IMAGE], last["next", K.RESULT_IMAGE]), step)
    log_episode_video(logger, run_dir, batch, step)


def log_episode_video(logger, run_dir: Path, batch, step: int, *, fps: int = 2) -> Path:
    """An MP4 of the batch's actions, one before / goal / result strip per frame (wandb: a Video)."""
    import cv2

    from torchrl_pp.record.pictures import before_goal_result

    frames = [before_goal_result(t[K.PLACE_IMAGE], t[K.GOAL_IMAGE], t["next", K.RESULT_IMAGE], scale=2) for t in batch]
    path = run_dir / "pictures" / f"episode-{step:07d}.mp4"
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()
    if logger is not None and type(logger).__name__ == "WandbLogger":
        import wandb

        logger.experiment.log({"episode": wandb.Video(str(path), format="mp4"), "actions": step})
    return path


def resume(run_dir, *, overrides: list[str] | None = None, evaluate: bool = True) -> Path:
    """Continue a run from its last checkpoint; ``overrides`` may e.g. raise ``collect.total_actions``."""
    run_dir = Path(run_dir)
    cfg_file = run_dir / "config.yaml"
    if not cfg_file.is_file():
        raise UserError(f"'{run_dir}' is not a run folder (no config.yaml).", "give the folder `torchrl-pp train` printed, e.g. runs/quickstart-...")
    try:
        tree = yaml.safe_load(cfg_file.read_text())
    except yaml.YAMLError:
        raise UserError(f"'{cfg_file}' is corrupt.", "restore it from the run's checkpoint or start a new run")
    cfg = load_recipe(str(cfg_file), overrides or [])
    cfg.recipe = tree.get("recipe", cfg.recipe)
    if overrides:
        check_run_config(cfg)  # a bad override leaves the run's config as it was
        cfg_file.write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
    return train(cfg, run_dir=run_dir, evaluate=evaluate, _resume=True)
