"""``PickPlaceEnv``: the two-bin SAPIEN cell as a TorchRL environment, one step = one pick-and-place."""
from __future__ import annotations

import dataclasses
import math
import os
from typing import TYPE_CHECKING

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_pp import keys as K
from torchrl_pp.geometry import BIN_HALF_SIZE, CANVAS, PIXEL_SIZE, pad_floor_height, shows_object

from .camera import DepthNoise
from .cell import BIN_CENTERS, Cell
from .cell_options import CELL_OPTION_NAMES, CellOptions
from .goals import Goal, GoalDatabase, GoalObject, load_layout
from .gripper import OPENINGS
from .metrics import TOPPLE_TILT, is_toppled, placement_error
from .objects import make_object_set
from .oracle import (ORACLE_FORCED, ORACLE_GRASP_POSE, ORACLE_GRASP_PRIMITIVE, ORACLE_PLACE_POSE, jaws_inside,
                     oracle_action)

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence
    from typing import Any, Protocol

    from .objects import ObjectSpec

    class _CellProfile(Protocol):
        """What :meth:`PickPlaceEnv.from_profile` reads of a :class:`~torchrl_pp.config.profile.Profile`."""

        def env_kwargs(self) -> dict: ...

    # one goal layout: objects (or ``(name, x, y, theta)``) in the place bin's frame, or a layout file
    Layout = Sequence[GoalObject | tuple[str, float, float, float]] | str | os.PathLike

__all__ = ["PickPlaceEnv", "GOAL_MODES", "OBJECTS_PUT_BACK", "GRASP_BIN"]

GOAL_MODES = ("database", "layout", "random", "none")
OBJECTS_PUT_BACK = "objects_put_back"  # () int64: cumulative count of objects put back into a bin
GRASP_BIN = "grasp_bin"                # () int64: index of the bin grasped from (diagnostic)
_MAX_Z = 0.15
IN_HAND_LOOK_Z = 0.25  # m: the TCP's height for the look under the hand (the bins' contents stay 8 cm below it)
# m: a guarded place (place_search) searches where its descent stops this much above the height the
# images expect (measured on the peg board, 100 tries: stops with the object in its hole within 0.3 mm
# of it, stops on a rim 2.5 mm or more above it, a triangular prism's least: its fingertips stand
# 2.5 mm above its base)
PLACE_SEARCH_MARGIN = 0.0015


def _in_hand(obj_pose, tcp) -> tuple:
    """An object's planar pose ``(x, y, theta)`` in the frame of the TCP pose ``tcp`` (``x, y, z, theta``)."""
    c, s = math.cos(tcp[3]), math.sin(tcp[3])
    dx, dy = obj_pose[0] - tcp[0], obj_pose[1] - tcp[1]
    return (c * dx + s * dy, -s * dx + c * dy, obj_pose[3] - tcp[3])


def _carry(in_hand, tcp) -> tuple:
    """The planar pose of an object held at ``in_hand`` when the TCP is at ``tcp``; inverse of :func:`_in_hand`."""
    c, s = math.cos(tcp[3]), math.sin(tcp[3])
    return (tcp[0] + c * in_hand[0] - s * in_hand[1], tcp[1] + s * in_hand[0] + c * in_hand[1], tcp[3] + in_hand[2])


class PickPlaceEnv(EnvBase):
    """Self-supervised pick-and-place in a two-bin cell (Berscheid et al., RA-L 2020).

    **Task**: grasp one object from the grasp bin and place it in the place bin so that the
    place bin looks like the goal image. One step is one whole pick-and-place action.

    **Randomisations**: object types (uniform from the object set), positions (uniform in the
    bin, resting flat; overlapping ones are dropped onto a pile), yaw (uniform), depth-camera
    noise (1 mm, invalid pixels at edges, camera jitter; ``noise=False`` switches it off),
    goals (database: a previously seen place-bin state; random: one object type of the grasp
    bin at a uniform free pose; layout: given demonstrations).

    **Success conditions**: grasp success (the reward) = finger width after lifting > 5 mm
    and unchanged within 3 mm; place success = the released object rests inside the place
    bin; placement error = ground-truth translation (mm) and symmetry-aware rotation (deg)
    error of the placed object against the nearest goal object of its type (nan without one),
    both at their centres (where the images see them; a goal's copies rest as the real objects do,
    so the oracle's exact placements read under a millimetre for every set, screws included);
    toppled = the placed object's z axis tilts more than 25 deg.

    **Self-supervised resets** (as on the real robot): bin roles swap when the grasp bin's heightmap
    shows no object (:func:`~torchrl_pp.geometry.shows_object`: what a real cell's camera can tell,
    not the simulator's object list) or after ``max_failed_grasps`` failed grasps in a row; a new place-bin episode then begins. With
    ``clear_place_bin`` (evaluation) the bins never swap: after every action the objects in the
    place bin go back into the grasp bin, so each goal is shown in an empty place bin and the
    grasp bin keeps its clutter, as in the paper's clutter experiments; every emptied place bin
    begins a new place-bin episode too.

    **Place-bin episodes**: ``bin_episode`` identifies the place bin's episode and ``bin_step``
    the action within it, so ``(bin_episode, bin_step)`` names a transition. Episode ids are
    ``base + k``: ``k`` counts the episodes since the reset and ``base`` is a random multiple of
    2**32 drawn at each reset from the operating system (not from the seeded streams), so the
    key stays unique across resets, curriculum stages, batched envs, worker processes and resumed
    runs that feed one store. Further hindsight pairs transitions on it.

    **Goal database**: the place bin's result after an action joins the database only when the grasp
    succeeded and the result shows an object (pixels above :data:`~torchrl_pp.geometry.OBJECT_MIN_HEIGHT`): a failed
    grasp leaves the bin as it was, and an empty bin is nothing to place.
    Objects that leave the bins (or keep moving) are put back into the grasp bin and counted
    (``objects_put_back``). The env never terminates; ``max_steps`` truncates. Without
    ``respawn_every``, the objects drawn at the reset stay for the whole episode; with it, every
    ``respawn_every``-th bin swap replaces them with a fresh draw (a person swapping the objects),
    so that a long self-supervised run sees every type of the set.

    Units and frames are those of :mod:`torchrl_pp.geometry` (metres, radians, bin frames,
    heightmaps ``(C, 110, 110)`` with row 0 = +y); keys are those of :mod:`torchrl_pp.keys`.
    Actions: ``("action", "grasp_pose")`` ``(x, y, z, theta)`` in the grasp bin's frame (z is the
    TCP = fingertip height target; the descent stops earlier on contact),
    ``("action", "grasp_primitive")`` an index into :data:`~torchrl_pp.envs.gripper.OPENINGS`,
    ``("action", "place_pose")`` in the place bin's frame (z: lowest TCP height; stops on contact).
    Unsafe actions (jaws outside the bin, z out of ``[0, 0.15]``, the approach hitting a bin wall)
    are refused: nothing moves and ``action_safe`` is False. Non-finite values or a primitive out of
    range raise ``ValueError``.

    Extra observation keys: ``oracle_grasp_pose``, ``oracle_grasp_primitive``, ``oracle_place_pose``
    (the ground-truth oracle's action for the current state, used by
    :class:`~torchrl_pp.envs.oracle.OraclePolicy`), ``oracle_forced`` (no clear grasp: the oracle
    tries a blocked one), ``objects_put_back``, ``grasp_bin``.

    Args:
        object_set: ``"primitives"``, ``"screws"``, ``"unknown"`` or a folder of meshes.
        mesh_size: for a folder of meshes: ``None`` (default) keeps each mesh's own size (metres), a
            number rescales each mesh's largest horizontal side to that many metres
            (:func:`~torchrl_pp.envs.objects.load_mesh_folder`).
        num_objects: objects per reset (all in the first grasp bin); an int or ``(low, high)``.
        goal_mode: one of :data:`GOAL_MODES`.
        layouts: goal layouts for ``goal_mode="layout"``: lists of
            :class:`~torchrl_pp.envs.goals.GoalObject` or layout file paths.
        noise: the depth noise model; ``True`` (default model), ``False`` (off) or a
            :class:`~torchrl_pp.envs.camera.DepthNoise`.
        rgb: add three colour channels to every image (``C = 4``).
        max_failed_grasps: failed grasps in a row that swap the bins (12, as the paper's code).
        max_steps: truncate after this many steps (``None``: never).
        respawn_every: at every this many bin swaps, replace all objects with a fresh draw of
            ``num_objects`` into the new grasp bin (0: never; the objects of the reset stay).
        clear_place_bin: after every action, put the place bin's objects back into the grasp bin
            (dropped at free spots, onto the pile where none is free) and never swap the bins.
        oracle_grasp_spread: the oracle's grasps (the ``oracle_*`` keys) move along their contact faces to a
            random point over this share (0 to 1) of the length where the pads hold the object; 0 grasps at
            the faces' centre, which only an object model knows (:func:`~torchrl_pp.envs.oracle.spread_grasp`).
        seed: seed; the same seed gives bitwise-identical images and poses.
        device: torch device of the outputs.
        goal_capacity: goal images the database keeps (the oldest go first).
        cell_options: the cell's options of ours, a :class:`~torchrl_pp.envs.cell_options.CellOptions`
            (default: none, the paper's cell): the look under the hand (``in_hand_look``), the guarded place
            (``place_search``), the set-backs (``reject_mismatch``, ``reject_height``) and the fine pictures
            (``fine_images``); they are also attributes of the env.
        **options: those fields as keywords (``PickPlaceEnv(in_hand_look=True, fine_images=3)``), replacing
            ``cell_options``' (:meth:`options_from`).

    The cell's options of ours are also fields of a :class:`~torchrl_pp.config.profile.Profile` (in mm and percent):
    :meth:`from_profile` takes them from one, as ``PickPlacePolicy.from_profile`` does the inference's.

    Examples:
        >>> from torchrl_pp.envs import PickPlaceEnv, OraclePolicy
        >>> env = PickPlaceEnv(num_objects=3, noise=False, seed=0)
        >>> td = env.rollout(2, OraclePolicy())
        >>> td["next", "reward"].shape
        torch.Size([2, 1])
        >>> env.configure(object_set="screws", num_objects=10)  # applied at the next reset
    """

    batch_locked = True

    def __init__(self, *, object_set: str | os.PathLike | Sequence[ObjectSpec] = "primitives",
                 mesh_size: float | None = None, num_objects: int | tuple[int, int] = 5, goal_mode: str = "database",
                 layouts: Sequence[Layout] | None = None, noise: bool | DepthNoise = True, rgb: bool = False,
                 max_failed_grasps: int = 12, max_steps: int | None = None, seed: int | None = 0,
                 device: str | torch.device = "cpu", goal_capacity: int = 256, respawn_every: int = 0,
                 clear_place_bin: bool = False, oracle_grasp_spread: float = 0.0, cell_options: CellOptions | None = None,
                 **options: Any):
        super().__init__(device=device, batch_size=torch.Size([]))
        self.cell_options = opts = self.options_from(cell_options, **options)
        self.fine_images, self.in_hand_look, self.place_search = opts.fine_images, opts.in_hand_look, opts.place_search
        self.reject_mismatch, self.reject_height = opts.reject_mismatch, opts.reject_height
        self.rgb = bool(rgb)
        self.channels = 4 if self.rgb else 1
        self.max_failed_grasps = int(max_failed_grasps)
        if int(respawn_every) < 0:
            raise ValueError(f"respawn_every must be >= 0 (0: never), got {respawn_every!r}")
        self.respawn_every = int(respawn_every)
        if not 0.0 <= float(oracle_grasp_spread) <= 1.0:
            raise ValueError(f"oracle_grasp_spread must be in [0, 1] (0: the faces' centre), got {oracle_grasp_spread!r}")
        self.oracle_grasp_spread = float(oracle_grasp_spread)
        self.max_steps = max_steps
        self.mesh_size = mesh_size
        self._config = {}
        self.configure(object_set=object_set, num_objects=num_objects, goal_mode=goal_mode, layouts=layouts, noise=noise,
                       clear_place_bin=clear_place_bin)
        self._apply_config()
        self.goal_db = GoalDatabase(capacity=goal_capacity)
        self.last_in_hand_picture = None  # the last action's in-hand picture (in_hand_look)
        self.cell = Cell(catalogue=self.catalogue, rgb=self.rgb, noise=self.noise, fine_images=self.fine_images,
                         in_hand_look=self.in_hand_look)
        self._make_specs()
        self._seed = 0 if seed is None else int(seed)
        self.rng = np.random.default_rng(self._seed)
        self.fine_rng = np.random.default_rng([self._seed, 1])
        self._built = False
        self.last_diag: dict | None = None
        self.last_in_hand: tuple | None = None

    @classmethod
    def from_profile(cls, profile: _CellProfile, **kwargs: Any) -> PickPlaceEnv:
        """A cell with the options of ``profile``, a :class:`~torchrl_pp.config.profile.Profile` (``load_profile("full")``
        makes one from a shipped name or a YAML file): the look under the hand, the guarded place, the set-backs
        and the fine pictures its readers need (:meth:`Profile.env_kwargs <torchrl_pp.config.profile.Profile.env_kwargs>`);
        ``kwargs`` are the other keywords and override the profile's.

        Examples:
            >>> from torchrl_pp.config.profile import load_profile
            >>> env = PickPlaceEnv.from_profile(load_profile("full"), num_objects=1, seed=0)  # doctest: +SKIP
            >>> env.in_hand_look, env.place_search, env.fine_images  # doctest: +SKIP
            (True, 0.0028, 3)
        """
        return cls(cell_options=CellOptions(**profile.env_kwargs()), **kwargs)

    @staticmethod
    def options_from(cell_options: CellOptions | None = None, **options: Any) -> CellOptions:
        """``cell_options`` (default: none of ours) with the fields named in ``options`` replaced: the keywords
        ``fine_images``, ``in_hand_look``, ``place_search``, ``reject_mismatch`` and ``reject_height`` of
        :class:`PickPlaceEnv` (a ``ValueError`` where a value is out of range, a ``TypeError`` for another name).

        Examples:
            >>> PickPlaceEnv.options_from(CellOptions(in_hand_look=True), fine_images=3)
            CellOptions(fine_images=3, in_hand_look=True, place_search=0.0, reject_mismatch=0.0, reject_height=0.0)
        """
        unknown = [k for k in options if k not in CELL_OPTION_NAMES]
        if unknown:
            raise TypeError(f"PickPlaceEnv() got an unexpected keyword argument {unknown[0]!r}")
        base = CellOptions() if cell_options is None else cell_options
        return dataclasses.replace(base, **options) if options else base

    # ------------------------------------------------------------------ configuration
    def configure(self, *, object_set: str | os.PathLike | Sequence[ObjectSpec] | None = None,
                  num_objects: int | tuple[int, int] | None = None, goal_mode: str | None = None,
                  layouts: Sequence[Layout] | None = None, noise: bool | DepthNoise | None = None,
                  spawn_ids: Iterable[int | str] | None = None, clear_place_bin: bool | None = None) -> None:
        """Set options for the next reset (callable through ``SerialEnv``/``ParallelEnv`` workers).

        Args:
            object_set: a set name, a mesh folder or a list of :class:`~torchrl_pp.envs.objects.ObjectSpec`.
            num_objects: an int or ``(low, high)`` inclusive range.
            goal_mode: one of :data:`GOAL_MODES`.
            layouts: layouts for ``goal_mode="layout"`` (lists of GoalObject/tuples or file paths).
            noise: bool or :class:`DepthNoise`.
            spawn_ids: exactly these object types (catalogue indices or names) at every reset,
                instead of ``num_objects`` uniform draws (evaluation scenes); ``()`` restores them.
            clear_place_bin: empty the place bin into the grasp bin after every action (see the class).
        """
        if goal_mode is not None and goal_mode not in GOAL_MODES:
            raise ValueError(f"goal_mode must be one of {GOAL_MODES}, got {goal_mode!r}")
        if num_objects is not None:
            lo, hi = (num_objects, num_objects) if isinstance(num_objects, int) else tuple(num_objects)
            if not (0 <= lo <= hi <= 100):
                raise ValueError(f"num_objects must be within 0..100, got {num_objects!r}")
        for k, v in dict(object_set=object_set, num_objects=num_objects, goal_mode=goal_mode, layouts=layouts,
                         noise=noise, spawn_ids=spawn_ids, clear_place_bin=clear_place_bin).items():
            if v is not None:
                self._config[k] = v

    def _apply_config(self):
        cfg = self._config
        if "object_set" in cfg:
            cat = make_object_set(cfg.pop("object_set"), mesh_size=self.mesh_size)
            if not cat:
                raise ValueError("the object set is empty")
            self.catalogue = cat
            self.names = {o.name: i for i, o in enumerate(cat)}
            if hasattr(self, "cell"):
                self.cell.catalogue = cat
        if "num_objects" in cfg:
            n = cfg.pop("num_objects")
            self.num_objects = (n, n) if isinstance(n, int) else tuple(int(v) for v in n)
        if "goal_mode" in cfg:
            self.goal_mode = cfg.pop("goal_mode")
        if "noise" in cfg:
            n = cfg.pop("noise")
            self.noise = n if isinstance(n, DepthNoise) else DepthNoise(enabled=bool(n))
            if hasattr(self, "cell"):
                self.cell.noise = self.noise
        if "layouts" in cfg:
            self.layouts = [self._resolve_layout(lay) for lay in (cfg.pop("layouts") or [])]
        if not hasattr(self, "layouts"):
            self.layouts = []
        if "spawn_ids" in cfg:
            ids = []
            for i in cfg.pop("spawn_ids"):
                if isinstance(i, str):
                    if i not in self.names:
                        raise ValueError(f"spawn_ids: {i!r} is not in the object set ({', '.join(self.names)})")
                    i = self.names[i]
                if not 0 <= int(i) < len(self.catalogue):
                    raise ValueError(f"spawn_ids: index {i} out of range 0..{len(self.catalogue) - 1}")
                ids.append(int(i))
            self.spawn_ids = tuple(ids)
        if not hasattr(self, "spawn_ids"):
            self.spawn_ids = ()
        if "clear_place_bin" in cfg:
            self.clear_place_bin = bool(cfg.pop("clear_place_bin"))
        if self.goal_mode == "layout" and not self.layouts:
            raise ValueError("goal_mode='layout' needs layouts=[...]")

    def _resolve_layout(self, lay):
        if isinstance(lay, (str,)) or hasattr(lay, "__fspath__"):
            lay = load_layout(lay)
        out = []
        for o in lay:
            o = o if isinstance(o, GoalObject) else GoalObject(*o)
            if o.name not in self.names:
                raise ValueError(f"layout object {o.name!r} is not in the object set ({', '.join(self.names)})")
            out.append((self.names[o.name], float(o.x), float(o.y), float(o.theta)))
        return out

    # ------------------------------------------------------------------ specs
    def _make_specs(self):
        img = (self.channels, CANVAS, CANVAS)
        f32 = torch.float32
        obs = {
            K.GRASP_IMAGE: Unbounded(img, dtype=f32),
            K.PLACE_IMAGE: Unbounded(img, dtype=f32),
            K.GOAL_IMAGE: Unbounded(img, dtype=f32),
            K.PIXEL_SIZE: Unbounded((1,), dtype=f32),
            K.RESULT_IMAGE: Unbounded(img, dtype=f32),
            K.GRASP_SUCCESS: Categorical(2, (1,), dtype=torch.bool),
            K.PLACE_SUCCESS: Categorical(2, (1,), dtype=torch.bool),
            K.ACTION_SAFE: Categorical(2, (1,), dtype=torch.bool),
            K.BIN_EPISODE: Unbounded((), dtype=torch.int64),
            K.BIN_STEP: Unbounded((), dtype=torch.int64),
            K.PLACE_ERROR_MM: Unbounded((1,), dtype=f32),
            K.PLACE_ERROR_DEG: Unbounded((1,), dtype=f32),
            K.TOPPLED: Categorical(2, (1,), dtype=torch.bool),
            K.OBJECT_ID: Unbounded((), dtype=torch.int64),
            ORACLE_GRASP_POSE: Unbounded((4,), dtype=f32),
            ORACLE_GRASP_PRIMITIVE: Unbounded((), dtype=torch.int64),
            ORACLE_PLACE_POSE: Unbounded((4,), dtype=f32),
            ORACLE_FORCED: Categorical(2, (1,), dtype=torch.bool),
            OBJECTS_PUT_BACK: Unbounded((), dtype=torch.int64),
            GRASP_BIN: Unbounded((), dtype=torch.int64),
        }
        if self.sets_back:  # only then: the buffers of runs without it keep their layout
            obs[K.GRASP_REJECTED] = Categorical(2, (1,), dtype=torch.bool)
        if self.fine_images > 1:
            fine = (1, self.fine_images * CANVAS, self.fine_images * CANVAS)
            obs.update({k: Unbounded(fine, dtype=f32) for k in (K.FINE_GRASP_IMAGE, K.FINE_PLACE_IMAGE, K.FINE_GOAL_IMAGE)})
        self.observation_spec = Composite(obs, shape=())
        lo = torch.tensor([-BIN_HALF_SIZE, -BIN_HALF_SIZE, 0.0, -math.pi])
        hi = torch.tensor([BIN_HALF_SIZE, BIN_HALF_SIZE, _MAX_Z, math.pi])
        self.action_spec = Composite(
            {K.ACTION: Composite({
                "grasp_pose": Bounded(lo, hi, (4,), dtype=f32),
                "grasp_primitive": Categorical(len(OPENINGS), (), dtype=torch.int64),
                "place_pose": Bounded(lo, hi, (4,), dtype=f32),
            }, shape=())}, shape=())
        self.reward_spec = Composite({K.REWARD: Unbounded((1,), dtype=f32)}, shape=())
        self.done_spec = Composite({
            "done": Categorical(2, (1,), dtype=torch.bool),
            "terminated": Categorical(2, (1,), dtype=torch.bool),
            "truncated": Categorical(2, (1,), dtype=torch.bool),
        }, shape=())

    # ------------------------------------------------------------------ seeding / reset
    def _set_seed(self, seed: int | None):
        self._seed = 0 if seed is None else int(seed)
        self.rng = np.random.default_rng(self._seed)
        self.fine_rng = np.random.default_rng([self._seed, 1])  # the fine pictures' noise: self.rng's stream stays as it is
        return seed

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._apply_config()
        self.cell.catalogue = self.catalogue
        self.cell.noise = self.noise
        self.cell.build(seed=self._seed)
        self.cell.fine_rng = self.fine_rng  # one stream through the resets, as self.rng
        self.goal_db.clear()
        self.grasp_bin, self.place_bin = 0, 1
        self.cell.spawn(self.grasp_bin, self._draw_objects(), self.rng)
        self._episode_base = int.from_bytes(os.urandom(4), "little") % (1 << 31) << 32
        self.bin_episode = self._episode_base
        self.bin_step = 0
        self.failed_in_row = 0
        self.steps = 0
        self._layout_images = {}
        self._render_bins()
        self._choose_goal()
        self._oracle = self._compute_oracle()
        return self._observation(result=self._images[self.place_bin], diag=None, reset=True)

    def _draw_objects(self) -> list[int]:
        """Catalogue ids for a new set of objects: ``spawn_ids``, or ``num_objects`` uniform draws."""
        if self.spawn_ids:
            return [int(i) for i in self.spawn_ids]
        lo, hi = self.num_objects
        n = int(self.rng.integers(lo, hi + 1))
        return [int(i) for i in self.rng.integers(0, len(self.catalogue), n)] if n else []

    def _respawn(self) -> None:
        """Replace every object with a fresh draw in the grasp bin.

        The goal database keeps the states seen so far (the paper's "range of previously seen
        states"): goals may show earlier objects, as on a robot whose objects a person swapped.
        """
        self.cell.remove_objects()
        self.cell.spawn(self.grasp_bin, self._draw_objects(), self.rng)
        self._render_bins()

    def _clear_place_bin(self) -> bool:
        """Put every object of the place bin back into the grasp bin, let them settle, take new images.
        Returns whether there was anything to clear."""
        placed = self.cell.objects_in(self.place_bin)
        if not placed:
            return False
        for o in placed:
            self.cell.put_back(o, self.grasp_bin, self.rng, count=False)
            self.cell.settle(max_time=0.6)  # one by one: each lands on the pile as it is when it drops
        self._render_bins()
        return True

    def _new_bin_episode(self) -> None:
        """The place bin's content was reset (a bin swap or an emptied place bin): a new episode begins."""
        self.bin_episode += 1
        self.bin_step = 0

    # ------------------------------------------------------------------ pictures
    def _render_bins(self) -> None:
        """Take both bins' pictures now (and their fine pictures, with ``fine_images``)."""
        self._images = self.cell.render_both(rng=self.rng)
        self._fine = [self.cell.fine_picture(b) for b in range(len(self._images))]

    def _render_layout(self, layout, *, keep_existing: bool = False) -> tuple:
        """A demonstrated goal's picture of the place bin and its fine picture (``None`` without)."""
        img = self.cell.render_layout(self.place_bin, layout, rng=self.rng, keep_existing=keep_existing)
        return img, self.cell.fine_picture(self.place_bin)

    def _fine_goal_entry(self) -> dict:
        """``{fine_goal_image: ...}`` with ``fine_images`` (a goal without a fine picture, a database
        state or ``goal_mode="none"``'s, is its image's heights repeated), else ``{}``."""
        if self.fine_images == 1:
            return {}
        f, fine = self.fine_images, self.goal.fine
        if fine is None:
            fine = np.repeat(np.repeat(np.asarray(self.goal.image[:1], np.float32), f, 1), f, 2)
        return {K.FINE_GOAL_IMAGE: torch.from_numpy(np.ascontiguousarray(fine, dtype=np.float32))}

    # ------------------------------------------------------------------ goals / oracle
    def _bin_objects(self, b):
        return tuple((o.catalogue_id, *self.cell.bin_pose(o, b)[:2], self.cell.bin_pose(o, b)[3]) for o in self.cell.objects_in(b))

    def _choose_goal(self):
        mode = self.goal_mode
        if mode == "none":
            self.goal = Goal(np.zeros((self.channels, CANVAS, CANVAS), np.float32), (), "none")
        elif mode == "database":
            if len(self.goal_db):
                self.goal = self.goal_db.sample(self.rng)
            else:
                self.goal = Goal(self._images[self.place_bin], self._bin_objects(self.place_bin), "database",
                                 fine=self._fine[self.place_bin])
        elif mode == "layout":
            k = int(self.rng.integers(len(self.layouts)))
            key = (k, self.place_bin)
            if key not in self._layout_images:
                self._layout_images[key] = self._render_layout(self.layouts[k])
            self.goal = Goal(self._layout_images[key][0], tuple(self.layouts[k]), "layout", fine=self._layout_images[key][1])
        else:  # random: one object type of the grasp bin at a free pose of the place bin
            objs = self.cell.objects_in(self.grasp_bin)
            if not objs:
                self.goal = Goal(self._images[self.place_bin], (), "random", fine=self._fine[self.place_bin])
                return
            o = objs[int(self.rng.integers(len(objs)))]
            x, y, _ = self.cell._free_spot(self.place_bin, o.spec, self.rng, self.cell._placed_circles(self.place_bin))
            lim = BIN_HALF_SIZE - o.spec.radius - 0.02
            x, y = float(np.clip(x, -lim, lim)), float(np.clip(y, -lim, lim))
            th = float(self.rng.uniform(-math.pi, math.pi))
            lay = [(o.catalogue_id, x, y, th)]
            img, fine = self._render_layout(lay, keep_existing=True)
            self.goal = Goal(img, tuple(lay), "random", fine=fine)

    def set_goal(self, layout: Layout) -> TensorDictBase:
        """Demonstrate a new goal for the current place bin now (an instruction list's next step).

        The goal holds until the next step, which chooses again by ``goal_mode``; call this
        after every step to follow a sequence of goals.

        Args:
            layout: a list of :class:`~torchrl_pp.envs.goals.GoalObject` (or ``(name, x, y, theta)``)
                in the place bin's frame, or a layout file.

        Returns:
            the observation entries that change (goal image and the oracle's action), to
            ``update`` the current observation with.

        Examples:
            >>> # doctest: +SKIP
            >>> td = env.reset()
            >>> td.update(env.set_goal([("cube", 0.0, 0.02, 0.0)]))
        """
        lay = self._resolve_layout(layout)
        img, fine = self._render_layout(lay)
        self.goal = Goal(img, tuple(lay), "layout", fine=fine)
        self._oracle = self._compute_oracle()
        gpose, gprim, ppose, _, forced = self._oracle
        return TensorDict({
            **self._fine_goal_entry(),
            K.GOAL_IMAGE: torch.from_numpy(np.ascontiguousarray(img, dtype=np.float32)),
            ORACLE_GRASP_POSE: torch.from_numpy(np.asarray(gpose, np.float32)),
            ORACLE_GRASP_PRIMITIVE: torch.tensor(int(gprim), dtype=torch.int64),
            ORACLE_PLACE_POSE: torch.from_numpy(np.asarray(ppose, np.float32)),
            ORACLE_FORCED: torch.tensor([bool(forced)]),
        }, batch_size=[], device=self.device)

    def _unfilled_goal(self):
        """Goal objects that no object of their type occupies yet (within 1 cm)."""
        here = [(o.catalogue_id, self.cell.bin_pose(o, self.place_bin)) for o in self.cell.objects_in(self.place_bin)]
        return [g for g in self.goal.objects
                if not any(cid == g[0] and math.hypot(p[0] - g[1], p[1] - g[2]) < 0.01 for cid, p in here)]

    def _compute_oracle(self):
        return oracle_action(self.cell, self.grasp_bin, self.place_bin, self.goal.objects, self.rng,
                             height=self._images[self.grasp_bin][0], grasp_spread=self.oracle_grasp_spread)

    def oracle(self) -> tuple[np.ndarray, int, np.ndarray, int, bool]:
        """The ground-truth oracle action for the current state: ``(grasp_pose, primitive, place_pose, object_id, forced)``."""
        return self._oracle

    # ------------------------------------------------------------------ step
    def _check_action(self, gp, prim, pp):
        if not (np.isfinite(gp).all() and np.isfinite(pp).all()):
            raise ValueError(f"action poses must be finite, got grasp {gp.tolist()} place {pp.tolist()}")
        if not 0 <= prim < len(OPENINGS):
            raise ValueError(f"grasp_primitive must be in 0..{len(OPENINGS) - 1}, got {prim}")
        opening = OPENINGS[prim]
        safe = (jaws_inside(gp[0], gp[1], gp[3], opening, z=gp[2]) and jaws_inside(pp[0], pp[1], pp[3], opening, z=pp[2])
                and 0.0 <= gp[2] <= _MAX_Z and 0.0 <= pp[2] <= _MAX_Z)
        return bool(safe)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        gp = tensordict.get(K.GRASP_POSE).detach().cpu().double().numpy().reshape(-1)
        pp = tensordict.get(K.PLACE_POSE).detach().cpu().double().numpy().reshape(-1)
        prim = int(tensordict.get(K.GRASP_PRIMITIVE).reshape(-1)[0])
        rise = tensordict.get(K.PLACE_RISE, None)
        rise = math.nan if rise is None else float(rise.reshape(-1)[0])
        if gp.shape != (4,) or pp.shape != (4,):
            raise ValueError(f"grasp_pose and place_pose must have shape (4,), got {gp.shape} and {pp.shape}")
        safe = self._check_action(gp, prim, pp)
        self._unfilled = self._unfilled_goal()
        self.last_diag = None  # ground-truth details of this action (eval only; not in the tensordict)
        self.last_in_hand = None  # the held object's centre (x, y, theta) in the TCP frame after the lift
        diag = self._execute(gp, prim, pp, rise) if safe else None
        if diag is None:
            diag = dict(safe=False, grasp=False, place=False, err_mm=math.nan, err_deg=math.nan, toppled=False, obj=-1)
        self.steps += 1
        # bookkeeping of the finished action
        out_episode, out_step = self.bin_episode, self.bin_step
        result = self._images_result if diag["safe"] else self._images[self.place_bin]
        out_grasp_bin = self.grasp_bin
        self.bin_step += 1
        self.failed_in_row = 0 if diag["grasp"] and not diag.get("rejected") else self.failed_in_row + 1
        if diag["grasp"] and not diag.get("rejected") and shows_object(result):
            self.goal_db.add(result, self._bin_objects(self.place_bin))
        if self.clear_place_bin:
            if self._clear_place_bin():
                self._new_bin_episode()
        elif not shows_object(self._images[self.grasp_bin]) or self.failed_in_row >= self.max_failed_grasps:
            self.grasp_bin, self.place_bin = self.place_bin, self.grasp_bin
            self._new_bin_episode()
            self.failed_in_row = 0
            if self.respawn_every and self.bin_episode % self.respawn_every == 0:
                self._respawn()
        self._choose_goal()
        self._oracle = self._compute_oracle()
        td = self._observation(result=result, diag=diag, reset=False)
        td.set(K.BIN_EPISODE, torch.tensor(out_episode, dtype=torch.int64))
        td.set(K.BIN_STEP, torch.tensor(out_step, dtype=torch.int64))
        td.set(GRASP_BIN, torch.tensor(out_grasp_bin, dtype=torch.int64))
        td.set(K.REWARD, torch.tensor([float(diag["grasp"])], dtype=torch.float32))
        trunc = self.max_steps is not None and self.steps >= self.max_steps
        td.set("terminated", torch.zeros(1, dtype=torch.bool))
        td.set("truncated", torch.tensor([trunc]))
        td.set("done", torch.tensor([trunc]))
        return td

    def _execute(self, gp, prim, pp, rise=math.nan) -> dict | None:
        cell, g = self.cell, self.cell.gripper
        opening = OPENINGS[prim]
        gc, pc = BIN_CENTERS[self.grasp_bin], BIN_CENTERS[self.place_bin]
        tilts = {id(o): cell.bin_pose(o, self.grasp_bin)[4] for o in cell.objects_in(self.grasp_bin)}  # before the grasp
        res = g.grasp(gc[0] + gp[0], gc[1] + gp[1], gc[2] + gp[2], gp[3], opening, obstacles=set(cell.walls))
        if res["collided"]:
            g.go_park()
            cell.settle(max_time=0.3)
            self._render_bins()
            return None
        held, landing, rejected = None, None, False
        look, search = {}, {}  # the look under the hand's and the guarded place's diagnostics
        self.last_in_hand_picture = None
        if res["success"]:
            ent = g.held_entity({o.entity for o in cell.objects})
            held = next((o for o in cell.objects if o.entity is ent), None)
            if held is not None and self.in_hand_look:
                pp, look = self._look_in_hand(pp, opening, gp, res["contact_z"] - gc[2])
            rejected = self._another_object(look)
            if held is not None and not rejected:  # where the plan puts the object: the lifted in-hand pose, carried rigidly
                self.last_in_hand = _in_hand(cell.bin_pose(held, self.grasp_bin, centre=True), gp)
                landing = _carry(self.last_in_hand, pp)
            if rejected:  # another object than the goal's: set it down where it lay, place nothing
                g.place(gc[0] + gp[0], gc[1] + gp[1], gc[2] + gp[2], gp[3], opening)
            else:
                search = self._place(pp, opening, rise, res["contact_z"])
        else:
            g.open(opening)
        g.go_park()
        cell.settle(max_time=0.4, min_time=0.02)
        diag = dict(look, **search, safe=True, grasp=bool(res["success"]), rejected=rejected, place=False, err_mm=math.nan, err_deg=math.nan,
                    toppled=False, obj=-1 if held is None else held.catalogue_id,
                    plan_mm=math.nan, plan_deg=math.nan, release_mm=math.nan,
                    grasp_tilt_deg=math.degrees(tilts.get(id(held), math.nan)) if held is not None else math.nan)
        if held is not None:
            in_place = cell.which_bin(held) == self.place_bin
            # measured at the centre against the goal's copy's centre (they differ from the slot, its
            # origin, for a type that rests tilted: a screw's by 0.83 mm, Cell.rest_pose)
            x, y, z, th, tilt = cell.bin_pose(held, self.place_bin, centre=True)
            diag["place"] = bool(in_place and np.linalg.norm(held.body.linear_velocity) < 0.02)
            diag["toppled"] = is_toppled(tilt)
            slots = [cell.slot_centre(cid, self.place_bin, gx, gy, gth)
                     for cid, gx, gy, gth in self._unfilled if cid == held.catalogue_id]
            cands = [placement_error((x, y, th), s, symmetry=held.spec.symmetry) for s in slots]
            if cands and in_place:
                diag["err_mm"], diag["err_deg"] = min(cands)
                # the same slot, for the rigid landing (the plan's own error) and the release's drift
                slot = slots[cands.index(min(cands))]
                diag["plan_mm"], diag["plan_deg"] = placement_error(landing, slot, symmetry=held.spec.symmetry)
                diag["release_mm"] = placement_error((x, y, th), landing)[0]
        self._render_bins()
        result = self._images[self.place_bin]
        stray = cell.stray_objects(max_tilt=TOPPLE_TILT)
        if stray:
            for o in stray:
                cell.put_back(o, self.grasp_bin, self.rng)
            cell.settle(max_time=0.6)
            self._render_bins()
        self._images_result = result
        self.last_diag = diag
        return diag

    def _place(self, pp, opening, rise, grasp_contact_z) -> dict:
        """Place the held object at ``pp`` (the place bin's frame); guarded where ``place_search`` is on.
        Returns the guarded place's diagnostic (empty for the paper's place)."""
        g, gc, pc = self.cell.gripper, BIN_CENTERS[self.grasp_bin], BIN_CENTERS[self.place_bin]
        if self.place_search <= 0:
            g.place(pc[0] + pp[0], pc[1] + pp[1], pc[2] + pp[2], pp[3], opening)
            return {}
        # a guarded place; it searches where the object stops well above the goal's height: the TCP's world
        # height with the object at rest as the goal shows it, or with the pads on what the place image shows
        # under them, whichever is higher (an object sunk into a hole no wider than itself stops with its pads
        # on the rim)
        place_image = self._fine[self.place_bin] if self.fine_images > 1 else self._images[self.place_bin][:1]
        pads = pad_floor_height(torch.from_numpy(np.asarray(place_image)), pp[[0, 1, 3]], g.width,
                                pixel_size=PIXEL_SIZE / self.fine_images)
        expected = max(grasp_contact_z - gc[2] + rise, pads) + pc[2]
        placed = g.place(pc[0] + pp[0], pc[1] + pp[1], pc[2] + pp[2], pp[3], opening,
                         max_contact_z=expected + PLACE_SEARCH_MARGIN if math.isfinite(rise) else math.inf,
                         search_radius=self.place_search)
        return dict(search_probes=placed["probes"], search_found=placed["found"],
                    contact_above_mm=1000 * (placed["contact_z"] - expected) if math.isfinite(rise) else math.nan)

    @property
    def sets_back(self) -> bool:
        """Whether the cell sets back an object the look tells is not the goal's (``reject_mismatch``, ``reject_height``)."""
        return self.reject_mismatch > 0 or self.reject_height > 0

    def _another_object(self, look: dict) -> bool:
        """Whether the look's diagnostic says the held object is not the goal's (NaN: it cannot tell)."""
        mismatch = look.get("look_mismatch", math.nan)
        off_mm = abs(look.get("look_height_mm", math.nan) - look.get("goal_height_mm", math.nan))
        return bool((self.reject_mismatch and mismatch > self.reject_mismatch)
                    or (self.reject_height and off_mm > 1000 * self.reject_height))

    def _look_in_hand(self, pp, opening, gp, contact_height) -> tuple[np.ndarray, dict]:
        """``in_hand_look``: the place moved by the look under the hand (the plan where its fit fails,
        or where the moved place would put the jaws outside the bin), and the look's diagnostic
        (``contact_height``: the TCP's height in the grasp bin's frame when the jaws closed)."""
        from .in_hand_alignment import held_height, refine_place_in_hand

        g = self.cell.gripper
        g.raise_to(IN_HAND_LOOK_Z)
        picture = self.cell.render_in_hand()
        self.last_in_hand_picture = picture
        if self.fine_images > 1:  # the grasp bin's pictures are still those before the grasp
            goal, place = self._fine_goal_entry()[K.FINE_GOAL_IMAGE].numpy(), self._fine[self.place_bin]
            grasp = self._fine[self.grasp_bin]
        else:
            goal, place = np.asarray(self.goal.image[:1], np.float32), self._images[self.place_bin][:1]
            grasp = self._images[self.grasp_bin][:1]
        pose, info = refine_place_in_hand(torch.from_numpy(picture), torch.from_numpy(goal), torch.from_numpy(place),
                                          torch.from_numpy(pp), jaw_width=g.width,
                                          pixel_size=PIXEL_SIZE / self.fine_images)
        moved = pose.numpy().astype(np.float64)
        ok = info["aligned"] and jaws_inside(moved[0], moved[1], moved[3], opening, z=moved[2])
        diag = dict(look_aligned=bool(ok), look_shift_mm=info["shift_mm"] if ok else 0.0,
                    look_turn_deg=info["turn_deg"] if ok else 0.0, look_mismatch=info["mismatch"],
                    look_tilt_deg=info["tilt_deg"], goal_height_mm=1000 * info["goal_height"],
                    look_height_mm=1000 * held_height(torch.from_numpy(picture), torch.from_numpy(np.asarray(grasp)), gp,
                                                      contact_height=contact_height, jaw_width=g.width,
                                                      pixel_size=PIXEL_SIZE / self.fine_images))
        return (moved if ok else pp), diag

    def _observation(self, *, result, diag, reset) -> TensorDictBase:
        gpose, gprim, ppose, _, forced = self._oracle
        d = diag or dict(safe=True, grasp=False, place=False, err_mm=math.nan, err_deg=math.nan, toppled=False, obj=-1)
        t = torch.from_numpy
        td = TensorDict({
            K.GRASP_IMAGE: t(np.ascontiguousarray(self._images[self.grasp_bin])),
            K.PLACE_IMAGE: t(np.ascontiguousarray(self._images[self.place_bin])),
            K.GOAL_IMAGE: t(np.ascontiguousarray(self.goal.image, dtype=np.float32)),
            K.PIXEL_SIZE: torch.tensor([PIXEL_SIZE], dtype=torch.float32),
            K.RESULT_IMAGE: t(np.ascontiguousarray(result)),
            K.GRASP_SUCCESS: torch.tensor([d["grasp"]]),
            K.PLACE_SUCCESS: torch.tensor([d["place"]]),
            K.ACTION_SAFE: torch.tensor([d["safe"]]),
            K.BIN_EPISODE: torch.tensor(self.bin_episode, dtype=torch.int64),
            K.BIN_STEP: torch.tensor(self.bin_step, dtype=torch.int64),
            K.PLACE_ERROR_MM: torch.tensor([d["err_mm"]], dtype=torch.float32),
            K.PLACE_ERROR_DEG: torch.tensor([d["err_deg"]], dtype=torch.float32),
            K.TOPPLED: torch.tensor([d["toppled"]]),
            K.OBJECT_ID: torch.tensor(d["obj"], dtype=torch.int64),
            ORACLE_GRASP_POSE: t(np.asarray(gpose, np.float32)),
            ORACLE_GRASP_PRIMITIVE: torch.tensor(int(gprim), dtype=torch.int64),
            ORACLE_PLACE_POSE: t(np.asarray(ppose, np.float32)),
            ORACLE_FORCED: torch.tensor([bool(forced)]),
            OBJECTS_PUT_BACK: torch.tensor(self.cell.put_back_count, dtype=torch.int64),
            **self._fine_goal_entry(),
            **({} if self.fine_images == 1 else {
                K.FINE_GRASP_IMAGE: t(np.ascontiguousarray(self._fine[self.grasp_bin])),
                K.FINE_PLACE_IMAGE: t(np.ascontiguousarray(self._fine[self.place_bin]))}),
            GRASP_BIN: torch.tensor(self.grasp_bin, dtype=torch.int64),
        }, batch_size=[], device=self.device)
        if self.sets_back:
            td.set(K.GRASP_REJECTED, torch.tensor([bool(d.get("rejected", False))]))
        if reset:
            td.set("done", torch.zeros(1, dtype=torch.bool))
            td.set("terminated", torch.zeros(1, dtype=torch.bool))
            td.set("truncated", torch.zeros(1, dtype=torch.bool))
        return td

    # ------------------------------------------------------------------ ground truth
    def object_poses(self, bin_index: int | None = None, *, centre: bool = False) -> list:
        """Ground truth: ``(name, bin, x, y, z, theta, tilt)`` of every object (bin frame); ``centre``:
        ``x, y, z`` at the object's centre rather than its origin (:meth:`Cell.bin_pose`)."""
        out = []
        for o in self.cell.objects:
            b = self.cell.which_bin(o)
            if bin_index is None or b == bin_index:
                out.append((o.name, b, *self.cell.bin_pose(o, b if b >= 0 else 0, centre=centre)))
        return out
