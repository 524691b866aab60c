"""Shared pieces of the evaluation suite: statistics, the compared systems, pictures, logging.

Examples:
    >>> stats([1.0, 2.0, 3.0])["mean"], round(stats([1.0, 2.0, 3.0])["sem"], 3)
    (2.0, 0.577)
    >>> stats([])["n"]
    0
"""
from __future__ import annotations

import contextlib
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from torchrl_pp import keys as K

if TYPE_CHECKING:
    import os
    from collections.abc import Callable, Iterable, Iterator, Sequence
    from typing import Any

    from tensordict import TensorDictBase
    from torchrl.record.loggers import Logger
    from tqdm import tqdm

    from torchrl_pp.config.profile import Profile
    from torchrl_pp.envs.camera import DepthNoise
    from torchrl_pp.envs.peg_board import PegBoard
    from torchrl_pp.envs.pick_place_env import PickPlaceEnv
    from torchrl_pp.nets import PickPlaceNets

__all__ = ["stats", "fmt", "fmt_rate", "System", "reseed_policy", "seed_scene", "make_systems", "act", "PictureRecorder",
           "log_results", "scene_env", "progress_bar", "advance", "progress_note", "bar_safe_log"]


def stats(values: Iterable[float | None]) -> dict:
    """``n``, ``mean``, ``sem`` (standard error, ddof 1) and ``median`` of the finite values."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"n": 0, "mean": float("nan"), "sem": float("nan"), "median": float("nan")}
    sem = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else float("nan")
    return {"n": int(v.size), "mean": float(v.mean()), "sem": sem, "median": float(np.median(v))}


def fmt(s: dict, unit: str = "", digits: int = 1) -> str:
    """``mean ± sem unit (n=..)`` or ``–`` without values."""
    if not s or not s.get("n"):
        return "–"
    sem = "" if not np.isfinite(s["sem"]) else f" ± {s['sem']:.{digits}f}"
    return f"{s['mean']:.{digits}f}{sem}{unit} (n={s['n']})"


def fmt_rate(s: dict) -> str:
    """A rate's stats (values 0/1) as ``pct ± sem % (n=..)``."""
    if not s or not s.get("n"):
        return "–"
    sem = "" if not np.isfinite(s["sem"]) else f" ± {100 * s['sem']:.0f}"
    return f"{100 * s['mean']:.0f}{sem} % (n={s['n']})"


@dataclass
class System:
    """A compared system: its name and TorchRL policy (``keep_maps`` on for the model's pictures).

    ``scene_seeded``: the experiments reseed the policy's own random stream (its proposal draws)
    from each scene's seed, as they seed the env (:func:`seed_scene`); ``False``: one stream
    runs on through the whole evaluation.
    """

    name: str
    policy: object
    scene_seeded: bool = True


def reseed_policy(policy: object, seed: int) -> bool:
    """Reseed ``policy.generator`` (a ``torch.Generator``: the model's and the random policy's draws) and
    clear what it remembers of the last scene (``PickPlacePolicy.forget``).

    Returns whether the policy had one (the oracle draws from the env's stream, seeded with it).

    Examples:
        >>> from torchrl_pp.policy.exploration import RandomPickPlacePolicy
        >>> p = RandomPickPlacePolicy(seed=0); _ = torch.rand(3, generator=p.generator)
        >>> reseed_policy(p, 7), torch.equal(torch.rand(3, generator=p.generator), torch.rand(3, generator=torch.Generator().manual_seed(7)))
        (True, True)
    """
    if hasattr(policy, "forget"):  # a new scene: no failed grasp of the last one to avoid
        policy.forget()
    gen = getattr(policy, "generator", None)
    if not isinstance(gen, torch.Generator):
        return False
    gen.manual_seed(int(seed))
    return True


def seed_scene(env: PickPlaceEnv, system: System, seed: int) -> None:
    """Seed one scene: the env, and the system's policy from the same seed when ``system.scene_seeded``.

    With the policy reseeded, a scene's actions depend on its seed alone, not on what the
    experiments before it drew: an experiment, or one cell, run alone reproduces the suite's,
    and two settings compared on the same scenes are compared on the same draws.
    """
    env.set_seed(seed)
    if system.scene_seeded:
        reseed_policy(system.policy, seed)


def make_systems(nets: PickPlaceNets, *, rotations: int, proposals: int, seed: int, baselines: bool | Sequence[str] = True,
                 names: Sequence[str] = ("default", "separated", "random", "oracle"),
                 profile: str | Profile | dict | None = None, scene_seeded: bool = True,
                 **policy_kwargs: Any) -> list[System]:
    """The compared systems: ``default`` (N proposals), ``separated`` (N = 1, greedy), ``random``, ``oracle``.

    Args:
        nets: the trained :class:`~torchrl_pp.nets.PickPlaceNets`.
        rotations: rotations of the inference (the recipe's).
        proposals: ``N`` of the default system.
        seed: seed of the policies' generators.
        baselines: include the baselines (``False``: the default system only; names such as ``("separated",)``: those).
        names: which systems, in order.
        profile: how the two model systems act (:class:`~torchrl_pp.config.profile.Profile`, a shipped name or a dict of
            fields; ``None``: the paper's cell): its selection (the separated system's is always greedy), re-ranking,
            alignment, goal prior and avoided grasps. Its cell options are the env's
            (:meth:`PickPlaceEnv.from_profile <torchrl_pp.envs.PickPlaceEnv.from_profile>`).
        scene_seeded: the experiments reseed each policy's draws per scene (:class:`System`).
        policy_kwargs: :class:`~torchrl_pp.config.policy_options.PolicyOptions` fields over the profile's (in metres),
            e.g. ``place_rotations=81``.

    Examples:
        >>> from torchrl_pp.nets import PickPlaceNets, NetConfig
        >>> systems = make_systems(PickPlaceNets(NetConfig(width=0.25)), rotations=3, proposals=4, seed=0, profile="aligned")
        >>> [s.name for s in systems], systems[0].policy.align_candidates, systems[1].policy.num_proposals
        (['default', 'separated', 'random', 'oracle'], 8, 1)
    """
    from torchrl_pp.config.profile import load_profile
    from torchrl_pp.envs import OraclePolicy
    from torchrl_pp.policy.exploration import RandomPickPlacePolicy
    from torchrl_pp.policy.inference import PickPlacePolicy

    options = load_profile(profile).policy_options(**policy_kwargs)

    def model(n):
        selection = options.selection if n > 1 else "greedy"  # N = 1 greedy: the separated system
        return PickPlacePolicy(nets, options=options.replace(rotations=rotations, selection=selection, num_proposals=n),
                               keep_maps=True, generator=torch.Generator().manual_seed(seed))

    make = {"default": lambda: model(proposals), "separated": lambda: model(1),
            "random": lambda: RandomPickPlacePolicy(seed=seed), "oracle": OraclePolicy}
    names = [n for n in names if n == "default" or baselines is True or (not isinstance(baselines, bool) and n in baselines)]
    return [System(n, make[n](), scene_seeded) for n in names]


def act(env: PickPlaceEnv, policy: Callable[[TensorDictBase], TensorDictBase],
        td: TensorDictBase) -> TensorDictBase:
    """One pick-and-place action: the policy on ``td``, then ``env.step``; returns the stepped td."""
    with torch.no_grad():
        td = policy(td)
    return env.step(td)


class PictureRecorder:
    """Saves example heatmaps (:func:`~torchrl_pp.record.pictures.inference_picture`) and
    before / goal / result triples of the first ``per_tag`` actions of each experiment.

    Args:
        out_dir: the report folder; pictures go to ``out_dir/pictures``.
        per_tag: pictures per experiment tag.
    """

    def __init__(self, out_dir: str | os.PathLike, *, per_tag: int = 1):
        self.dir = Path(out_dir) / "pictures"
        self.per_tag = int(per_tag)
        self.count: dict = {}
        self.files: list = []

    def __call__(self, tag: str, policy: Any, td: TensorDictBase) -> None:
        """Record the stepped ``td`` of ``policy`` (only model policies give heatmaps)."""
        k = self.count.get(tag, 0)
        if not tag or k >= self.per_tag:
            return
        self.count[tag] = k + 1
        from torchrl_pp.record.pictures import before_goal_result
        from torchrl_pp.record.pictures import inference_picture, save_png

        self.dir.mkdir(parents=True, exist_ok=True)
        name = tag.replace("/", "_")
        last = getattr(policy, "last", None)
        if last:
            imgs = [td[key].float() for key in (K.GRASP_IMAGE, K.PLACE_IMAGE, K.GOAL_IMAGE)]
            self.files.append(save_png(self.dir / f"{name}_{k}_heatmaps.png", inference_picture(last[0], *imgs, policy=policy)))
        strip = before_goal_result(td[K.PLACE_IMAGE], td[K.GOAL_IMAGE], td["next", K.RESULT_IMAGE])
        self.files.append(save_png(self.dir / f"{name}_{k}_before_goal_result.png", strip))


def _walk(prefix: str, obj, out: dict) -> None:
    if isinstance(obj, dict):
        if "n" in obj and "mean" in obj:
            for k in ("mean", "sem", "n"):
                out[f"{prefix}/{k}"] = obj[k]
            return
        for k, v in obj.items():
            _walk(f"{prefix}/{k}" if prefix else str(k), v, out)
    elif isinstance(obj, (bool, int, float, np.floating, np.integer)) and not isinstance(obj, bool):
        out[prefix] = float(obj)


def flatten_numbers(results: dict, prefix: str = "eval") -> dict:
    """Every number of a results tree as ``{"eval/a/b/mean": value}``.

    Examples:
        >>> flatten_numbers({"sel": {"x": {"n": 2, "mean": 0.5, "sem": 0.1}}, "t": 3})
        {'eval/sel/x/mean': 0.5, 'eval/sel/x/sem': 0.1, 'eval/sel/x/n': 2, 'eval/t': 3.0}
    """
    out: dict = {}
    _walk(prefix, results, out)
    return out


def log_results(logger: Logger | None, results: dict, *, step: int = 0) -> int:
    """Send every finite number of ``results`` to a TorchRL logger (``log_scalar``); returns the count."""
    if logger is None:
        return 0
    n = 0
    for name, v in flatten_numbers(results).items():
        if v is not None and np.isfinite(v):
            logger.log_scalar(name, float(v), step=step)
            n += 1
    return n


@contextlib.contextmanager
def scene_env(env: PickPlaceEnv | None = None, *, noise: bool | DepthNoise = True, rgb: bool = False, seed: int = 0,
              fixtures: Iterable[PegBoard] = (), spawn_ids: Iterable[int | str] = (),
              **cfg: Any) -> Iterator[PickPlaceEnv]:
    """A :class:`~torchrl_pp.envs.PickPlaceEnv` configured for one experiment.

    The suite shares one env (a new one costs seconds: the renderer compiles its pipelines
    on a new scene's first pictures); ``env=None`` makes a private one, closed afterwards.
    ``cfg`` are ``configure`` options (``object_set``, ``num_objects``, ``goal_mode``, ``layouts``,
    ``clear_place_bin``); ``fixtures`` go to ``env.cell.fixtures``; the fixtures, ``spawn_ids`` and
    ``clear_place_bin`` are undone on exit.

    Examples:
        >>> with scene_env(None, object_set="screws", num_objects=5, goal_mode="random") as env:  # doctest: +SKIP
        ...     td = env.reset()
    """
    from torchrl_pp.envs import PickPlaceEnv

    own = env is None
    if own:
        env = PickPlaceEnv(noise=noise, rgb=rgb, seed=seed, **cfg)
    else:
        env.configure(noise=noise, **cfg)
    env.configure(spawn_ids=tuple(spawn_ids))
    env.cell.fixtures = list(fixtures)
    if not own:
        env.reset()  # apply the options now: catalogue and names are the experiment's from here on
    try:
        yield env
    finally:
        env.cell.fixtures = []
        env.configure(spawn_ids=(), clear_place_bin=False)
        if own:
            env.close()


def progress_bar(name: str, total: int, *, unit: str = "placement", enabled: bool | None = False) -> tqdm:
    """One experiment's progress bar on stderr: ``name``, the count out of ``total`` ``unit`` s, the rate and an ETA.

    Args:
        name: the experiment's name (the bar's label).
        total: the placements / trials / tries the experiment will count.
        unit: what one step of the bar is.
        enabled: ``True``: a bar; ``False``: none (the object's methods do nothing); ``None``: tqdm's rule,
            a bar only where stderr is a terminal.

    The bar only counts: it draws no random numbers and changes no result.

    Examples:
        >>> with progress_bar("placement", 3, enabled=False) as bar:
        ...     advance(bar, 3)
        >>> bar.n  # a disabled bar does not count
        0
    """
    from tqdm import tqdm

    return tqdm(total=int(total), desc=name, unit=unit or "it", disable=_disable(enabled),
                file=sys.stderr, dynamic_ncols=True, leave=True)


def _disable(enabled: bool | None):
    return None if enabled is None else not enabled


def advance(progress: tqdm | None, n: int = 1) -> None:
    """Advance an experiment's ``progress`` bar (``None``: none) by ``n`` (nothing when ``n <= 0``)."""
    if progress is not None and n > 0:
        progress.update(int(n))


def progress_note(progress: tqdm | None, text: str) -> None:
    """Show which cell an experiment's bar is at (``None``: no bar)."""
    if progress is not None:
        progress.set_postfix_str(text, refresh=False)


def bar_safe_log(log: Callable[..., Any] | None) -> Callable[..., None] | None:
    """``log`` wrapped so its lines print above the progress bars on the terminal, not through them."""
    if log is None:
        return None
    from tqdm import tqdm

    def write(*args: Any, **kwargs: Any) -> None:
        with tqdm.external_write_mode():
            log(*args, **kwargs)

    return write
