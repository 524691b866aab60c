"""Fully-convolutional pick-and-place inference, as the paper's Fig. 4 (§III-D).

The grasp image and the (place-before, goal) pair are rotated over a set of angles
(:func:`torchrl_pp.geometry.default_rotations`, 37 by default); the Grasp and Place FCNNs
run over the whole rotated canvases and give the reward maps ``psi`` (``A x P x 40 x 40``,
stride 2) and ``xi_p`` (``A x 79 x 79``); ``N`` grasps and ``N`` places are sampled without
replacement with ``p ∝ psi^alpha`` and ``p ∝ xi_p^alpha``; the Merge NN scores all
``N x N`` pairs from ``z_g - z_p``; a selection function picks one pair by ``psi * xi``.

Two implementations give the same result (``tests/test_inference.py`` checks it):

* ``fast=False`` ("dense"): the paper's recipe literally, every head at every cell.
* ``fast=True``: computes less, exactly:

  1. **Unsafe cells are never computed.** A cell whose jaws would leave the bin can never
     be chosen; the trunk and reward branch run only on the bounding box of each
     rotation's safe cells (a valid-conv output at a cell depends only on its window, so a
     sub-canvas gives the same numbers there).
  2. **Embeddings only at proposals.** ``z_g``/``z_p`` are needed at the ``N`` sampled
     cells only, so the embedding branch (the most expensive part of the Place NN) runs on
     ``N`` crops of the trunk features already computed for the reward maps (12x12 grasp,
     20x20 place), not on the whole canvas: the trunk runs once for both branches.
  3. **BatchNorm folded into the next conv** (exact for valid convs), no Dropout layers.
  4. Optional ``precision="bfloat16"`` autocast (3x the matmul rate on AVX512_BF16 CPUs);
     not bit-equal to float32: ``bench/bench_inference.py`` reports how often the chosen
     action differs.

Sampling without replacement ∝ ``psi^alpha`` uses the Gumbel-top-k trick on
``alpha * log(sigmoid(logit))``: exact, and it never underflows as ``psi^6`` would.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_pp.nets import PickPlaceNets, NetConfig
    >>> from torchrl_pp.policy.inference import PickPlacePolicy, PolicyOptions
    >>> options = PolicyOptions(rotations=5, num_proposals=10)
    >>> policy = PickPlacePolicy(PickPlaceNets(NetConfig(width=0.25)), options=options)
    >>> obs = TensorDict({k: torch.rand(1, 110, 110) * 0.02 for k in
    ...                   ("grasp_image", "place_image", "goal_image")}, [])
    >>> out = policy(obs)
    >>> out["action", "grasp_pose"].shape, out["action", "grasp_primitive"].dtype
    (torch.Size([4]), torch.int64)
"""
from __future__ import annotations

import contextlib
import math
from typing import TYPE_CHECKING, Any, NamedTuple, Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_pp import geometry as geo
from torchrl_pp.geometry import jaws_inside_bin  # noqa: F401  (re-exported: the one safety rule)
from torchrl_pp.config.policy_options import SELECTIONS, PolicyOptions, option_error
from torchrl_pp.errors import UserError
from torchrl_pp.nets.folding import fold_batchnorm
from torchrl_pp.policy.options import (JAW_LENGTH, JAW_THICKNESS, PICK_PLACE_SCORE, PSI, XI, XI_P,  # noqa: F401
                                       GeometryOptions, PolicyKeys)

if TYPE_CHECKING:
    from torchrl_pp.config.profile import Profile

__all__ = [
    "PickPlacePolicy",
    "PolicyOptions",
    "GeometryOptions",
    "PolicyKeys",
    "DEFAULT_OPENINGS",
    "PSI",
    "XI_P",
    "XI",
    "PICK_PLACE_SCORE",
    "jaws_inside_bin",
    "safe_grasp_mask",
    "safe_place_mask",
    "gumbel_topk",
    "SELECTIONS",
    "EXPLORATIONS",
]

DEFAULT_OPENINGS = geo.OPENINGS  # m: the screw model's pre-shaped openings
# JAW_THICKNESS, JAW_LENGTH (m) and the diagnostics' keys PSI, XI_P, XI, PICK_PLACE_SCORE: torchrl_pp.policy.options

# m: grasps tried by ``align_candidates`` lie at least this far apart, so that each try is another
# object or another part of a long one (the objects are 25-62 mm across).
ALIGN_CANDIDATE_SPACING = 0.015

# SELECTIONS ("greedy", "sample", "random"): torchrl_pp.config.policy_options
# oneDNN runs small-batch fp32 convs ~2x faster on channels_last inputs (measured here).
_MEMORY_FORMAT = [torch.channels_last]
EXPLORATIONS = (None, "random", "random_grasp", "random_place")


# --- safety -----------------------------------------------------------------------------------


def _cell_poses(angles, h, w, *, stride, size, pixel_size, window=geo.WINDOW):
    A = angles.numel()
    a = angles.view(A, 1, 1).expand(A, h, w)
    r = torch.arange(h, dtype=torch.float32).view(1, h, 1).expand(A, h, w)
    c = torch.arange(w, dtype=torch.float32).view(1, 1, w).expand(A, h, w)
    return geo.cell_to_pose(a, r, c, stride=stride, window=window, size=size, pixel_size=pixel_size)


def _map_size(size: int, stride: int, window: int = geo.WINDOW) -> int:
    return (size - window) // stride + 1


def safe_grasp_mask(angles: torch.Tensor, *, size: int = geo.CANVAS, pixel_size: float = geo.PIXEL_SIZE,
                    openings: Sequence[float] = DEFAULT_OPENINGS, stride: int = geo.GRASP_STRIDE,
                    **jaw_kwargs: float) -> torch.Tensor:
    """``(A, P, h, w)`` bool: grasp cells whose jaws (per primitive opening) stay in the bin.

    Examples:
        >>> m = safe_grasp_mask(geo.default_rotations(37))
        >>> m.shape, bool(m[:, 0].float().mean() > m[:, 3].float().mean())
        (torch.Size([37, 4, 40, 40]), True)
    """
    h = _map_size(size, stride)
    poses = _cell_poses(angles, h, h, stride=stride, size=size, pixel_size=pixel_size)
    return torch.stack([geo.jaws_inside_bin(poses, o, **jaw_kwargs) for o in openings], 1)


def safe_place_mask(angles: torch.Tensor, *, size: int = geo.CANVAS, pixel_size: float = geo.PIXEL_SIZE,
                    opening: float = max(DEFAULT_OPENINGS), **jaw_kwargs: float) -> torch.Tensor:
    """``(A, h, w)`` bool: place cells whose jaws, opened to ``opening`` to release, stay in the bin."""
    h = _map_size(size, 1)
    poses = _cell_poses(angles, h, h, stride=1, size=size, pixel_size=pixel_size)
    return geo.jaws_inside_bin(poses, opening, **jaw_kwargs)


# --- sampling -----------------------------------------------------------------------------------


def gumbel_topk(logp: torch.Tensor, k: int, *, generator: torch.Generator | None = None,
                noise: bool = True) -> torch.Tensor:
    """Indices of ``k`` draws without replacement from ``softmax(logp)`` (1-D; ``-inf`` = excluded).

    Gumbel-top-k: ``argtop_k(logp + G)`` with i.i.d. Gumbel ``G`` is distributed exactly as
    sequential sampling without replacement. ``noise=False`` gives the plain top-k.

    Examples:
        >>> import torch
        >>> gumbel_topk(torch.tensor([0.0, -float("inf"), 0.0]), 2).sort().values.tolist()
        [0, 2]
    """
    k = min(k, int(torch.isfinite(logp).sum()))
    if k == 0:
        raise ValueError("no admissible cell to sample from (every cell is unsafe?)")
    if noise:
        u = torch.rand(logp.shape, generator=generator, dtype=torch.float64).clamp_(1e-300, 1.0 - 1e-16)
        logp = logp.double() - torch.log(-torch.log(u))
    return torch.topk(logp, k).indices


# --- the policy ---------------------------------------------------------------------------------


def _rotation_angles(options: PolicyOptions):
    """``(grasp angles, place angles)`` (rad, 1-D float32) of the options' ``rotations`` and ``place_rotations``
    (the same tensor where the place takes the grasp's)."""
    r, pr = options.rotations, options.place_rotations
    angles = geo.default_rotations(r) if isinstance(r, int) else torch.as_tensor(r).float()
    if pr is None or (isinstance(pr, int) and pr == 0):
        return angles, angles
    return angles, geo.full_turn_rotations(pr) if isinstance(pr, int) else torch.as_tensor(pr).float()


def _best_pair_per_grasp(ranked: torch.Tensor, n_grasps: int, n_places: int) -> torch.Tensor:
    """Each grasp proposal's best pair (flat index ``i * n_places + j``) in the order of ``ranked`` (every pair, best
    first): the first pair of each grasp that appears there."""
    order = torch.arange(ranked.numel())
    first = torch.full((n_grasps,), ranked.numel()).scatter_reduce(0, ranked // n_places, order, "amin")
    return ranked[first[first < ranked.numel()].sort().values]


class _Maps(NamedTuple):
    """One observation's maps: the rotated canvases, the reward logits (``-inf`` at the cells left out), the nets
    that made them (BatchNorm-folded on the fast path) and what the embeddings come from (fast: each rotation's
    trunk features and box corner; dense: the embedding maps)."""

    grasp_canvas: torch.Tensor  # (A, C, H', W')
    place_canvas: torch.Tensor  # (A_p, 2C, H', W')
    grasp_logits: torch.Tensor  # (A, P, h, w)
    place_logits: torch.Tensor  # (A_p, h, w)
    nets: tuple                 # (grasp, place, merge)
    grasp_source: object
    place_source: object


class _Option:
    """A read-only attribute of the policy: the field of the same name of one of its option objects
    (``policy.goal_prior`` is ``policy.options.goal_prior``), so that the options stay the one source."""

    def __init__(self, group: str):
        self.group = group

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, policy, owner=None):
        return self if policy is None else getattr(getattr(policy, self.group), self.name)

    def __set__(self, policy, value):
        raise AttributeError(f"PickPlacePolicy.{self.name} is read-only: build the policy with "
                             f"{self.group}=policy.{self.group}.replace({self.name}=...)")


class PickPlacePolicy(TensorDictModuleBase):
    """The paper's pick-and-place inference (Fig. 4) as a TorchRL policy.

    Reads the grasp-bin, place-bin and goal images, writes the env's action keys
    (``("action", "grasp_pose")`` ``(4,)`` float32 ``x, y, z, theta``,
    ``("action", "grasp_primitive")`` ``()`` int64, ``("action", "place_pose")`` ``(4,)``)
    and diagnostics (``psi``, ``xi_p``, ``xi``, ``pick_place_score``, each ``(1,)``). Batch
    shapes ``()`` and ``(B, ...)`` both work (each element is planned on its own). Always in
    eval mode (BatchNorm running statistics, no Dropout) under ``torch.inference_mode``; the
    nets may be the trainer's: their training flags are restored and, with ``fast=True``,
    the BatchNorm-folded copies are rebuilt whenever a weight or statistic has changed
    (tensor version counters), so the policy never acts on stale weights.

    How it chooses is one frozen :class:`~torchrl_pp.config.policy_options.PolicyOptions` (metres; each field
    documented there): the rotations, the ``N`` proposals ∝ ``psi^alpha`` and the selection among the ``N x N``
    pairs (the paper), and ours: the Window Match NN's re-ranking (``rerank_top``), the place alignment
    (``align_place``, :mod:`torchrl_pp.policy.place_alignment`; the nets' place stays in the plan as
    ``planned_place_pose`` and ``place_rise`` is written, which a guarded place expects), the avoided grasps
    (``avoid_failed_grasp``: after a failed or set-back grasp, the next keeps away from it, until :meth:`forget`)
    and the goal prior (``goal_prior``: the grasps kept near the goal's object's best match in the grasp image,
    :func:`torchrl_pp.policy.goal_match.goal_matches`). A :class:`~torchrl_pp.config.profile.Profile` (mm and
    degrees, the user-facing object) builds them: ``PickPlacePolicy.from_profile(nets, "full")``
    (:meth:`from_profile`). The options' fields read as read-only attributes (``policy.num_proposals``).

    Args:
        nets: a :class:`~torchrl_pp.nets.PickPlaceNets` (or any module with ``grasp``,
            ``place``, ``merge`` FCNN-like nets: ``trunk``/``reward``/``embedding``,
            ``stride``, ``window``, ``trunk_window``; ``match`` for ``rerank_top``).
        options: a :class:`~torchrl_pp.config.policy_options.PolicyOptions` (``None``: the paper's inference).
        geometry: a :class:`~torchrl_pp.policy.options.GeometryOptions`: the gripper's openings (one per
            primitive), the jaws and the bin that decide the safe cells, the images' pixel (``None``: the cell's).
        keys: a :class:`~torchrl_pp.policy.options.PolicyKeys`: the tensordict keys read and written.
        exploration: ``None``; ``"random"`` (uniformly random safe grasp, primitive and place,
            the nets are not run); ``"random_grasp"`` / ``"random_place"`` (that half uniformly
            random, the other from the nets and the Merge NN). A plain attribute, as ``selection``
            (which starts as ``options.selection``): an exploration module may switch them between calls.
        fast: the exact fast path (module docstring) or the dense reference.
        precision: ``"float32"`` or ``"bfloat16"`` (autocast on the fast path's convolutions).
        generator: a ``torch.Generator`` for all randomness (``None``: global RNG). A plain attribute.
        keep_maps: keep the maps and proposals of the last call in :attr:`last` (for
            :mod:`torchrl_pp.record.pictures`). A plain attribute.
        buckets: fast path: rotations are batched in this many groups of similar
            safe-cell box shape (a speed knob only; the result does not depend on it).

    Raises:
        UserError: a bad option (one line naming it and the fix), e.g. openings that do not match the nets'
            primitives or ``rerank_top`` without a Window Match NN.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_pp.nets import PickPlaceNets, NetConfig
        >>> policy = PickPlacePolicy(PickPlaceNets(NetConfig(width=0.25)),
        ...                          options=PolicyOptions(rotations=3, num_proposals=4))
        >>> obs = TensorDict({k: torch.rand(2, 1, 110, 110) * 0.02 for k in
        ...                   ("grasp_image", "place_image", "goal_image")}, [2])
        >>> out = policy(obs)
        >>> out["action", "place_pose"].shape, out["pick_place_score"].shape
        (torch.Size([2, 4]), torch.Size([2, 1]))
        >>> policy.selection = "sample"; policy.exploration = "random"
        >>> policy(obs)["action", "grasp_primitive"].shape
        torch.Size([2])
        >>> policy.num_proposals, policy.options.goal_prior
        (4, 0.0)
    """

    # the options' fields, read-only (policy.options holds them)
    num_proposals = _Option("options")
    alpha = _Option("options")
    rerank_top = _Option("options")
    rerank_merge_weight = _Option("options")
    align_place = _Option("options")
    align_turn_deg = _Option("options")
    align_candidates = _Option("options")
    avoid_failed_grasp = _Option("options")
    avoid_memory = _Option("options")
    goal_prior = _Option("options")
    goal_prior_matches = _Option("options")
    openings = _Option("geometry")
    mask_unsafe = _Option("geometry")
    pixel_size = _Option("geometry")

    def __init__(self, nets: torch.nn.Module, *, options: PolicyOptions | None = None, geometry: GeometryOptions | None = None,
                 keys: PolicyKeys | None = None, exploration: str | None = None, fast: bool = True,
                 precision: str = "float32", generator: torch.Generator | None = None, keep_maps: bool = False,
                 buckets: int = 4):
        super().__init__()
        self.nets = nets
        self._options = PolicyOptions() if options is None else options
        self._geometry = GeometryOptions() if geometry is None else geometry
        self.keys = PolicyKeys() if keys is None else keys
        self._check_setup(nets, precision, exploration)
        self.angles, self.place_angles = _rotation_angles(self._options)
        self.selection, self.exploration = self._options.selection, exploration  # plain attributes
        self.fast, self.precision, self.generator, self.keep_maps = fast, precision, generator, keep_maps
        self.buckets = int(buckets)
        self.last: list[dict] | None = None
        self._mask_cache: dict = {}
        self._last_grasps: list | None = None  # (x, y) of each batch entry's last grasp, for avoid_failed_grasp
        self._failed_grasps: list | None = None  # each entry's failed grasps since its last success
        self.in_keys = list(self.keys.images)
        self.out_keys = list(self.keys.actions) + list(self.keys.infos)

    def _check_setup(self, nets, precision: str, exploration) -> None:
        """The checks that need the nets or the run knobs beside the options (which check themselves)."""
        for name, kind in (("options", PolicyOptions), ("geometry", GeometryOptions), ("keys", PolicyKeys)):
            given = type(getattr(self, name)).__name__
            if not isinstance(getattr(self, name), kind):
                raise UserError(f"PickPlacePolicy({name}=...) takes a {kind.__name__}, got {given}.",
                                f"write {name}={kind.__name__}(...)")
        if precision not in ("float32", "bfloat16"):
            raise option_error("PickPlacePolicy", "precision", precision, "is not float32 or bfloat16",
                               "write precision='float32' (or 'bfloat16' for autocast)")
        primitives = getattr(getattr(nets, "config", None), "primitives", len(self.openings))
        if len(self.openings) != primitives:
            raise option_error("GeometryOptions", "openings", self.openings,
                               f"gives {len(self.openings)} openings for {primitives} grasp primitives",
                               f"give one opening (m) per primitive, {primitives} in all")
        if self.rerank_top and getattr(nets, "match", None) is None:
            raise option_error("PolicyOptions", "rerank_top", self.rerank_top, "needs nets with a Window Match NN",
                               "write rerank_top=0, or use nets built with NetConfig(window_match=True)")
        self._check_modes(self._options.selection, exploration)

    @staticmethod
    def _check_modes(selection, exploration) -> None:
        if selection not in SELECTIONS:
            raise option_error("PickPlacePolicy", "selection", selection, "is not a selection",
                               "write selection=" + ", ".join(SELECTIONS))
        if exploration not in EXPLORATIONS:
            raise option_error("PickPlacePolicy", "exploration", exploration, "is not an exploration",
                               "write exploration=None, " + ", ".join(e for e in EXPLORATIONS if e))

    @property
    def options(self) -> PolicyOptions:
        """How the policy chooses (:class:`~torchrl_pp.config.policy_options.PolicyOptions`, frozen)."""
        return self._options

    @property
    def geometry(self) -> GeometryOptions:
        """The cell it plans in (:class:`~torchrl_pp.policy.options.GeometryOptions`, frozen)."""
        return self._geometry

    @property
    def place_opening(self) -> float:
        """The place's safety-check opening, metres (:attr:`GeometryOptions.release_opening`)."""
        return self._geometry.release_opening

    @property
    def jaw_kwargs(self) -> dict:
        """The jaw and bin keywords of the safety masks (:attr:`GeometryOptions.jaw_kwargs`)."""
        return self._geometry.jaw_kwargs

    @property
    def image_keys(self) -> tuple:
        """``(grasp, place, goal)`` image keys read (:attr:`PolicyKeys.images`)."""
        return self.keys.images

    @property
    def action_keys(self) -> tuple:
        """``(grasp_pose, grasp_primitive, place_pose)`` keys written (:attr:`PolicyKeys.actions`)."""
        return self.keys.actions

    @property
    def info_keys(self) -> tuple:
        """``(psi, xi_p, xi, score)`` keys written (a bootstrap policy writes the same)."""
        return self.keys.infos

    @classmethod
    def from_profile(cls, nets: torch.nn.Module, profile: Profile | str | dict | None = None,
                     **overrides: Any) -> "PickPlacePolicy":
        """A policy acting as ``profile`` says (:class:`~torchrl_pp.config.profile.Profile`, a shipped name such as
        ``"full"``, a YAML file or a dict of fields; ``None``: the paper's cell).

        Args:
            nets: the nets, as for the class.
            profile: the profile; its inference fields become the policy's options
                (:meth:`Profile.policy_options <torchrl_pp.config.profile.Profile.policy_options>`, metres).
            overrides: :class:`~torchrl_pp.config.policy_options.PolicyOptions` fields over the profile's (e.g.
                ``rotations=3``, ``align_candidates=2``, in metres), and the class's other keywords (``geometry``,
                ``generator``, ``keep_maps``, ...).

        The profile's ``None`` fields (``proposals``, ``place_rotations``, ``rerank_top``,
        ``rerank_merge_weight``) keep the options' defaults; :meth:`Profile.resolve
        <torchrl_pp.config.profile.Profile.resolve>` sets them from a model's recipe. The cell's options go to
        :meth:`PickPlaceEnv.from_profile <torchrl_pp.envs.PickPlaceEnv.from_profile>` with the same profile.

        Examples:
            >>> from torchrl_pp.nets import PickPlaceNets, NetConfig
            >>> policy = PickPlacePolicy.from_profile(PickPlaceNets(NetConfig(width=0.25)), "aligned", rotations=3)
            >>> policy.align_place, policy.align_candidates, policy.goal_prior, policy.angles.numel()
            (True, 8, 0.0, 3)
        """
        from torchrl_pp.config.profile import load_profile

        names = PolicyOptions.field_names()
        options = load_profile(profile).policy_options(**{k: v for k, v in overrides.items() if k in names})
        return cls(nets, options=options, **{k: v for k, v in overrides.items() if k not in names})


    # -- masks ---------------------------------------------------------------------------------

    def masks(self, size: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(grasp (A, P, h, w), place (A_p, h, w))`` bool safe-cell masks for ``size x size`` images."""
        key = (size, self.angles.numel(), self.place_angles.numel())
        if key not in self._mask_cache:
            gs = self.nets.grasp.stride
            if self.mask_unsafe:
                g = safe_grasp_mask(self.angles, size=size, pixel_size=self.pixel_size, openings=self.openings,
                                    stride=gs, **self.jaw_kwargs)
                p = safe_place_mask(self.place_angles, size=size, pixel_size=self.pixel_size,
                                    opening=self.place_opening, **self.jaw_kwargs)
            else:
                hg, hp = _map_size(size, gs), _map_size(size, 1)
                g = torch.ones(self.angles.numel(), len(self.openings), hg, hg, dtype=torch.bool)
                p = torch.ones(self.place_angles.numel(), hp, hp, dtype=torch.bool)
            self._mask_cache[key] = (g, p)
        return self._mask_cache[key]

    # -- maps ----------------------------------------------------------------------------------

    def _folded(self):
        """BatchNorm-folded copies of the three nets, rebuilt whenever a weight or a running
        statistic changed.

        The cache is keyed on the tensors' contents, not on their version counters: in a
        collector worker the weights arrive through shared memory or a ``.data`` copy, which
        moves no version counter there, so a version key kept the worker planning with the
        first weights it saw (measured: a worker's cache never refreshed, atomic or not).
        Summing every tensor costs about a millisecond per action.
        """
        nets = (self.nets.grasp, self.nets.place, self.nets.merge)
        with torch.no_grad():
            tensors = [t for n in nets for t in (*n.parameters(), *n.buffers()) if t.is_floating_point()]
            sums = torch.stack([t.sum(dtype=torch.float64) for t in tensors])
            squares = torch.stack([t.square().sum(dtype=torch.float64) for t in tensors])
            key = (tuple(id(t) for t in tensors), tuple(sums.tolist()), tuple(squares.tolist()))
        if getattr(self, "_fold_key", None) != key:
            self._fold_cache = tuple(fold_batchnorm(n) for n in nets)
            self._fold_key = key
        return self._fold_cache

    def _autocast(self):
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.fast and self.precision == "bfloat16")

    @staticmethod
    def _dense_maps(net, canvas):
        """Every head at every cell: reward logits (A, R, h, w), embedding maps (A, E, h, w)."""
        t = net.trunk(canvas)
        return net.reward(t).float(), net.embedding(t).float()

    @staticmethod
    def _fast_maps(net, canvas, cell_mask, n_out, buckets: int = 4):
        """Reward logits on each rotation's safe-cell bounding box only (-inf elsewhere).

        Returns the logits (A, R, h, w) and, per rotation, (trunk features, r0, c0) for the
        embedding crops. Rotations are grouped into ``buckets`` batches of similar box shape
        (each padded to its bucket's largest box): a batch of 8-16 images runs 2-3x faster
        per image in oneDNN than one image at a time, which outweighs the padding.
        """
        A, h, w = cell_mask.shape
        s, win = net.stride, net.window
        logits = torch.full((A, n_out, h, w), -math.inf)
        feats = [None] * A
        rows_any, cols_any = cell_mask.any(2), cell_mask.any(1)
        boxes = []
        for a in range(A):
            rr, cc = rows_any[a].nonzero().flatten(), cols_any[a].nonzero().flatten()
            if rr.numel():
                boxes.append((a, int(rr[0]), int(rr[-1]) + 1, int(cc[0]), int(cc[-1]) + 1))
        # Boxes change smoothly with the angle (tall near 0, wide near ±pi/2): bucket by aspect.
        boxes.sort(key=lambda b: (b[2] - b[1]) - (b[4] - b[3]))
        k = max(1, min(buckets, len(boxes)))
        for g in range(k):
            items = boxes[g * len(boxes) // k:(g + 1) * len(boxes) // k]
            if not items:
                continue
            bh = max(b[2] - b[1] for b in items)
            bw = max(b[4] - b[3] for b in items)
            # Grow each box to the bucket's shape, shifting it to stay inside the map.
            items = [(a, min(r0, h - bh), min(c0, w - bw)) for a, r0, _, c0, _ in items]
            ih, iw = s * (bh - 1) + win, s * (bw - 1) + win
            x = torch.stack([canvas[a, :, s * r0:s * r0 + ih, s * c0:s * c0 + iw] for a, r0, c0 in items])
            t = net.trunk(x.contiguous(memory_format=_MEMORY_FORMAT[0]))
            r = net.reward(t).float()
            for j, (a, r0, c0) in enumerate(items):
                logits[a, :, r0:r0 + bh, c0:c0 + bw] = r[j]
                feats[a] = (t[j], r0, c0)
        return logits, feats

    @staticmethod
    def _fast_embeddings(net, feats, cells):
        """Embedding branch on the trunk-feature crops of ``cells`` (n, 3) = (a, r, c) -> (n, E)."""
        tw = net.trunk_window
        crops = []
        for a, r, c in cells.tolist():
            t, r0, c0 = feats[a]
            crops.append(t[:, r - r0:r - r0 + tw, c - c0:c - c0 + tw])
        x = torch.stack(crops).contiguous(memory_format=_MEMORY_FORMAT[0])
        return net.embedding(x).float().flatten(1)

    # -- one observation -----------------------------------------------------------------------

    @contextlib.contextmanager
    def _eval(self):
        """Eval mode and inference mode for one call; the nets' training flags are restored."""
        nets = tuple(m for m in (self.nets.grasp, self.nets.place, self.nets.merge, getattr(self.nets, "match", None))
                     if m is not None)
        flags = [m.training for m in nets]
        try:
            for m in nets:
                m.eval()
            with torch.inference_mode():
                yield
        finally:
            for m, t in zip(nets, flags):
                m.train(t)

    def plan(self, grasp_image: torch.Tensor, place_image: torch.Tensor, goal_image: torch.Tensor, *,
             fine_images: tuple | None = None, avoid: tuple | None = None) -> dict:
        """Plan one action from unbatched ``(C, H, W)`` images; returns a dict of tensors.

        ``fine_images``: the three images' fine pictures ``(1, F H, F W)``, for ``align_place`` and ``goal_prior``.
        ``avoid``: ``(x, y)`` spots (m) no grasp may lie within ``avoid_failed_grasp`` of.

        Keys: ``grasp_pose`` (4,), ``grasp_primitive`` (), ``place_pose`` (4,), ``psi``,
        ``xi_p``, ``xi``, ``score`` (1,), ``grasp_cell`` (a, p, r, c), ``place_cell``
        (a, r, c); with ``keep_maps`` also ``angles``, ``place_angles``, ``grasp_logits`` (A, P, h, w),
        ``place_logits`` (A_p, h, w) (``-inf`` at unsafe cells), ``grasp_proposals`` (n, 4) /
        ``place_proposals`` (n, 3) cells, their ``*_proposal_poses`` (n, 3) and
        ``merge_logits`` (n_g, n_p); with ``align_place`` also ``planned_place_pose`` (the nets' place
        before the alignment), ``align_turn_deg`` (1,), ``place_rise`` (1,) and ``align_tries`` (1,), the grasps aligned
        (``align_candidates``); with ``goal_prior`` also ``goal_match`` (2,), the match the grasps were kept
        near (NaN: none). Runs in eval and inference mode.
        """
        matches = None
        if self.goal_prior > 0 and self.exploration is None:
            matches = self._goal_matches(grasp_image, place_image, goal_image, fine_images, avoid)
        with self._eval():
            plan, ranking = self._plan(grasp_image, place_image, goal_image, avoid=avoid, matches=matches)
            if self.align_place and self.selection == "greedy" and self.exploration is None:
                plan = self._align(plan, ranking, grasp_image, place_image, goal_image, fine_images)
        return plan

    def _goal_matches(self, grasp_image, place_image, goal_image, fine_images, avoid) -> list:
        """``goal_prior``: the ``(x, y)`` of the goal's object's best matches in the grasp image, best first,
        without those a remembered failed grasp lies within ``goal_prior`` of."""
        from torchrl_pp.policy.goal_match import goal_matches

        images, pixel = (grasp_image, place_image, goal_image), self.pixel_size
        if fine_images is not None:
            images, pixel = fine_images, self.pixel_size * grasp_image.shape[-1] / fine_images[0].shape[-1]
        found = goal_matches(*(i.detach().cpu().numpy() for i in images), count=self.goal_prior_matches,
                             spacing=self.goal_prior, pixel_size=pixel)
        return [(x, y) for x, y, _ in found
                if all(math.hypot(x - ax, y - ay) >= self.goal_prior for ax, ay in (avoid or ()))]

    def _plan(self, grasp_image: torch.Tensor, place_image: torch.Tensor, goal_image: torch.Tensor, avoid=None,
              matches=None):
        """The chosen pair's plan and, for greedy selection with ``align_candidates`` > 1 (else ``None``),
        ``(plan_of, ranked)``: a function from a flat pair index to its plan, and each grasp proposal's
        best pair's flat index, best first. ``matches``: ``goal_prior``'s spots, tried in turn.

        The steps: the safe cells (:meth:`_cells`), the reward maps (:meth:`_maps`), the proposals
        (:meth:`_proposals`), the Merge NN over their pairs (:meth:`_merge`), the choice (:meth:`_choose`).
        """
        self._check_modes(self.selection, self.exploration)
        out = {}
        gmask, pmask = self._cells(grasp_image.shape[-1], avoid, matches, out)
        shapes = (gmask.shape, pmask.shape)
        if self.exploration == "random":  # the paper's initial random data collection: no nets
            gi = gumbel_topk(torch.where(gmask.flatten(), 0.0, -math.inf), 1, generator=self.generator)
            pi = gumbel_topk(torch.where(pmask.flatten(), 0.0, -math.inf), 1, generator=self.generator)
            nan = torch.full((1,), math.nan)
            return self._finish(grasp_image, place_image, gi[0], pi[0], *shapes, nan, nan, nan, nan, out), None

        maps = self._maps(grasp_image, place_image, goal_image, gmask, pmask)
        gi, pi = self._proposals(maps, gmask, pmask)
        gcells = torch.stack(torch.unravel_index(gi, shapes[0]), -1)  # (n, 4) a, p, r, c
        pcells = torch.stack(torch.unravel_index(pi, shapes[1]), -1)  # (n, 3) a, r, c
        merge = self._merge(maps, gcells, pcells)  # (n_g, n_p)
        glogit = maps.grasp_logits.flatten()[gi]
        psi = torch.sigmoid(glogit)  # (n_g,)
        score = psi[:, None] * torch.sigmoid(merge)
        k, ranked = self._choose(glogit, merge, score, maps, gcells, pcells, out)
        if self.keep_maps:
            out.update(grasp_logits=maps.grasp_logits, place_logits=maps.place_logits, grasp_proposals=gcells,
                       place_proposals=pcells, merge_logits=merge, angles=self.angles.clone(),
                       place_angles=self.place_angles.clone())

        def pair(k: int, into: dict) -> dict:  # the plan of the flat pair index k
            i, j = divmod(k, score.shape[1])
            return self._finish(grasp_image, place_image, gi[i], pi[j], *shapes, psi[i:i + 1],
                                torch.sigmoid(maps.place_logits.flatten()[pi[j]]).view(1),
                                torch.sigmoid(merge[i, j]).view(1), score[i, j].view(1), into)

        ranking = None
        if self.selection == "greedy" and self.align_place and self.align_candidates > 1:
            ranking = (lambda k: pair(k, {}), _best_pair_per_grasp(ranked, *score.shape))
        return pair(k, out), ranking

    def _cells(self, size: int, avoid, matches, out: dict):
        """The cells the plan may choose: the safe ones (:meth:`masks`), without those near an avoided grasp
        (``avoid_failed_grasp``) and, for the goal prior, only those near the first of ``matches`` that leaves a
        safe grasp (``out["goal_match"]``: that match, NaN where none does)."""
        gmask, pmask = self.masks(size)
        if self.avoid_failed_grasp > 0:
            for xy in avoid or ():
                gmask = gmask & ~self._grasp_cells_near(size, gmask.shape, xy, self.avoid_failed_grasp)[:, None]
        if matches is not None:
            out["goal_match"] = torch.full((2,), math.nan)
            for xy in matches:  # the first match with a safe grasp near it
                near = gmask & self._grasp_cells_near(size, gmask.shape, xy, self.goal_prior)[:, None]
                if near.any():
                    gmask, out["goal_match"] = near, torch.tensor(xy, dtype=torch.float32)
                    break
        return gmask, pmask

    def _maps(self, grasp_image, place_image, goal_image, gmask, pmask) -> _Maps:
        """The rotated canvases and the reward logits over them (``-inf`` at the cells not in the masks), on the
        fast path or the dense one."""
        gcanvas = geo.rotate_images(grasp_image[None].float(), self.angles, pixel_size=self.pixel_size)[0]
        pg = torch.cat([place_image, goal_image], 0)[None].float()
        pcanvas = geo.rotate_images(pg, self.place_angles, pixel_size=self.pixel_size)[0]
        with self._autocast():
            if self.fast:
                nets = self._folded()
                glog, gsource = self._fast_maps(nets[0], gcanvas, gmask.any(1), gmask.shape[1], self.buckets)
                plog, psource = self._fast_maps(nets[1], pcanvas, pmask, 1, self.buckets)
            else:
                nets = (self.nets.grasp, self.nets.place, self.nets.merge)
                glog, gsource = self._dense_maps(nets[0], gcanvas)
                plog, psource = self._dense_maps(nets[1], pcanvas)
        return _Maps(gcanvas, pcanvas, torch.where(gmask, glog, -math.inf), torch.where(pmask, plog[:, 0], -math.inf),
                     nets, gsource, psource)

    def _proposals(self, maps: _Maps, gmask, pmask):
        """Flat indices of the grasp and the place proposals: ``N`` each ∝ ``psi^alpha``, ``xi_p^alpha`` (log-space),
        one uniform draw for a random half, the best cell each for the separated system (N = 1, greedy)."""
        glog, plog, N = maps.grasp_logits, maps.place_logits, self.num_proposals
        separated = N == 1 and self.selection == "greedy"
        random_g, random_p = self.exploration == "random_grasp", self.exploration == "random_place"
        g_lp = torch.where(gmask, 0.0, -math.inf) if random_g else self.alpha * F.logsigmoid(glog)
        p_lp = torch.where(pmask, 0.0, -math.inf) if random_p else self.alpha * F.logsigmoid(plog)
        # Separated: the best cell, ranked by the logit itself (sigmoid saturates).
        g_top, p_top = separated and not random_g, separated and not random_p
        gi = gumbel_topk(glog.flatten() if g_top else g_lp.flatten(), 1 if random_g else N, generator=self.generator,
                         noise=not g_top)
        pi = gumbel_topk(plog.flatten() if p_top else p_lp.flatten(), 1 if random_p else N, generator=self.generator,
                         noise=not p_top)
        return gi, pi

    def _merge(self, maps: _Maps, gcells, pcells) -> torch.Tensor:
        """``(n_g, n_p)`` Merge NN logits of every proposal pair, from the embeddings at the proposals' cells."""
        gnet, pnet, mnet = maps.nets
        with self._autocast():
            if self.fast:
                # Primitives share a cell's embedding: compute each (a, r, c) once.
                ucells, inv = torch.unique(gcells[:, [0, 2, 3]], dim=0, return_inverse=True)
                zg = self._fast_embeddings(gnet, maps.grasp_source, ucells)[inv]
                zp = self._fast_embeddings(pnet, maps.place_source, pcells)
            else:
                zg = maps.grasp_source[gcells[:, 0], :, gcells[:, 2], gcells[:, 3]]
                zp = maps.place_source[pcells[:, 0], :, pcells[:, 1], pcells[:, 2]]
            return mnet(zg[:, None, :], zp[None, :, :])[..., 0].float()

    def _choose(self, glogit, merge, score, maps: _Maps, gcells, pcells, out: dict):
        """The chosen pair's flat index by ``selection`` and, for greedy, every pair's flat index best first
        (``None`` otherwise): by ``psi * xi``, the Window Match NN's re-ranked pairs first (``rerank_top``)."""
        if self.selection == "sample":
            weights = score.flatten().double().clamp_min(0) + 1e-300
            return int(torch.multinomial(weights, 1, generator=self.generator)), None
        if self.selection == "random":
            return int(torch.randint(score.numel(), (1,), generator=self.generator)), None
        # log(psi * xi) in float64: float32 psi * xi rounds to exactly 1.0 for confident
        # pairs, and ties would then be broken by float noise.
        log_score = F.logsigmoid(glogit.double())[:, None] + F.logsigmoid(merge.double())
        ranked = torch.argsort(log_score.flatten(), descending=True, stable=True)
        if self.rerank_top:  # its pairs first, in its order; the rest by psi * xi
            top = self._rerank(log_score, merge, glogit, maps.grasp_canvas, maps.place_canvas, gcells, pcells, out)
            ranked = torch.cat([top, ranked[~torch.isin(ranked, top)]])
        return int(ranked[0]), ranked

    def _align(self, plan: dict, ranking, grasp_image, place_image, goal_image, fine_images=None) -> dict:
        """``align_place``: the plan's place aligned from the images (:mod:`torchrl_pp.policy.place_alignment`),
        their fine pictures where given (the template's ring and the search are in metres; the ring
        keeps its width).

        With ``align_candidates`` K > 1, a chosen grasp whose fit fails the check gives way to the next
        pairs in the ranking, one per grasp at least ``ALIGN_CANDIDATE_SPACING`` from those tried, up
        to K grasps in all; the first whose fit passes is taken, and if none does the chosen plan
        stands. Why: a fit fails where the grasp bin's object does not look from above as the goal's
        does: another type, or the right one lying on a side or leaning on others, which the place
        cannot correct.
        """
        from torchrl_pp.policy.place_alignment import align_place_pose

        images, pixel, factor = (grasp_image, place_image, goal_image), self.pixel_size, 1
        if fine_images is not None:
            factor = fine_images[0].shape[-1] / grasp_image.shape[-1]
            images, pixel = fine_images, self.pixel_size / factor

        def align(candidate):
            return align_place_pose(*images, candidate["grasp_pose"], candidate["place_pose"],
                                    turn_deg=self.align_turn_deg, pixel_size=pixel, ring=max(1, round(2 * factor)))

        pose, info = align(plan)
        chosen, tried = plan, [plan["grasp_pose"][:2]]
        if not info["aligned"] and self.align_candidates > 1 and ranking is not None:
            plan_of, ranked = ranking
            for k in ranked[1:].tolist():
                candidate = plan_of(k)
                xy = candidate["grasp_pose"][:2]
                if min(float(torch.linalg.vector_norm(xy - t)) for t in tried) < ALIGN_CANDIDATE_SPACING:
                    continue
                tried.append(xy)
                c_pose, c_info = align(candidate)
                if c_info["aligned"]:
                    chosen, pose, info = candidate, c_pose, c_info
                    break
                if len(tried) >= self.align_candidates:
                    break
        if chosen is not plan:
            plan.pop("xi_w", None)  # the Window Match NN's score was the first pair's
            plan.update(chosen)
        if info["aligned"]:
            pose[2] = geo.place_height(place_image[None].float(), pose[[0, 1, 3]][None])[0]  # the release height there
        plan["planned_place_pose"], plan["place_pose"] = plan["place_pose"], pose
        plan["align_turn_deg"] = torch.tensor([info["turn_deg"]], dtype=torch.float32)
        plan["place_rise"] = torch.tensor([info["rise"]], dtype=torch.float32)
        plan["align_tries"] = torch.tensor([len(tried)])
        return plan

    def _rerank(self, log_score, merge, grasp_logits, gcanvas, pcanvas, gcells, pcells, out) -> torch.Tensor:
        """The flat indices of the ``rerank_top`` best pairs, best first by the Window Match NN's score.

        The windows are the canvases' crops at the cells, which are the training windows of
        those poses (``tests/test_nets.py::test_dense_cell_equals_window_of_the_pose``).
        """
        n_p = log_score.shape[1]
        top = torch.topk(log_score.flatten(), min(self.rerank_top, log_score.numel())).indices
        i, j = top // n_p, top % n_p
        s, win, c = self.nets.grasp.stride, self.nets.grasp.window, gcanvas.shape[1]
        gw = torch.stack([gcanvas[a, :, s * r:s * r + win, s * q:s * q + win]
                          for a, r, q in gcells[i][:, [0, 2, 3]].tolist()])
        pw = torch.stack([pcanvas[a, :, r:r + win, q:q + win] for a, r, q in pcells[j].tolist()])
        with self._autocast():
            match = self.nets.match(gw, pw[:, :c], pw[:, c:])[:, 0].float()
        rescored = (F.logsigmoid(grasp_logits[i].double()) + self.rerank_merge_weight * F.logsigmoid(merge[i, j].double())
                    + F.logsigmoid(match.double()))
        ranked = torch.argsort(rescored, descending=True, stable=True)
        out["xi_w"] = torch.sigmoid(match[ranked[0]]).view(1)
        return top[ranked]

    def _grasp_cells_near(self, size: int, shape, xy, radius: float) -> torch.Tensor:
        """``(A, h, w)`` bool: the grasp cells whose TCP lies within ``radius`` (m) of ``xy``."""
        A, _, h, w = shape
        key = ("grasp_xy", size, A, h, w)
        if key not in self._mask_cache:  # every cell's TCP position, computed once per image size
            a, r, c = torch.meshgrid(torch.arange(A), torch.arange(h), torch.arange(w), indexing="ij")
            cells = torch.stack([a.flatten(), torch.zeros_like(a.flatten()), r.flatten(), c.flatten()], 1)
            self._mask_cache[key] = self.cell_poses(cells, grasp=True, size=size)[:, :2].reshape(A, h, w, 2)
        d2 = ((self._mask_cache[key] - torch.tensor(xy, dtype=torch.float32)) ** 2).sum(-1)
        return d2 < radius ** 2

    def cell_poses(self, cells: torch.Tensor, *, grasp: bool, size: int) -> torch.Tensor:
        """``(n, 4)`` grasp cells (a, p, r, c) or ``(n, 3)`` place cells (a, r, c) -> ``(n, 3)`` x, y, theta."""
        a, r, c = (cells[:, 0], cells[:, 2], cells[:, 3]) if grasp else (cells[:, 0], cells[:, 1], cells[:, 2])
        stride = self.nets.grasp.stride if grasp else 1
        angles = self.angles if grasp else self.place_angles
        return geo.cell_to_pose(angles[a], r.float(), c.float(), stride=stride, size=size,
                                pixel_size=self.pixel_size)

    def _finish(self, grasp_image, place_image, gflat, pflat, gshape, pshape, psi, xi_p, xi, score, out):
        size = grasp_image.shape[-1]
        gcell = torch.stack(torch.unravel_index(gflat, gshape))
        pcell = torch.stack(torch.unravel_index(pflat, pshape))
        gxyt = self.cell_poses(gcell[None], grasp=True, size=size)
        pxyt = self.cell_poses(pcell[None], grasp=False, size=size)
        # z from the unrotated images (geometry's conventions: median patch height + offset).
        gz = geo.grasp_height(grasp_image[None].float(), gxyt)
        pz = geo.place_height(place_image[None].float(), pxyt)
        gpose = torch.stack([gxyt[0, 0], gxyt[0, 1], gz[0], gxyt[0, 2]])
        ppose = torch.stack([pxyt[0, 0], pxyt[0, 1], pz[0], pxyt[0, 2]])
        if "grasp_proposals" in out:
            out["grasp_proposal_poses"] = self.cell_poses(out["grasp_proposals"], grasp=True, size=size)
            out["place_proposal_poses"] = self.cell_poses(out["place_proposals"], grasp=False, size=size)
        out.update(grasp_pose=gpose.float(), grasp_primitive=gcell[1].long(), place_pose=ppose.float(),
                   psi=psi.float(), xi_p=xi_p.float(), xi=xi.float(), score=score.float(),
                   grasp_cell=gcell, place_cell=pcell)
        return out

    # -- TensorDict interface ------------------------------------------------------------------

    def forget(self) -> None:
        """Forget the last grasps (``avoid_failed_grasp``): the next call avoids nothing."""
        self._last_grasps = None
        self._failed_grasps = None

    def _avoided_grasps(self, tensordict: TensorDictBase, n: int) -> list:
        """Per batch entry, the ``(x, y)`` of the last ``avoid_memory`` failed grasps since its last successful
        one (``avoid_failed_grasp``): ``[]`` after a success."""
        last = self._last_grasps
        if (self.avoid_failed_grasp <= 0 or last is None or len(last) != n
                or self.keys.grasp_success not in tensordict.keys(include_nested=True)):
            self._failed_grasps = None
            return [[] for _ in range(n)]
        ok = tensordict.get(self.keys.grasp_success).reshape(n).clone()
        if self.keys.grasp_rejected in tensordict.keys(include_nested=True):  # set back: as good as failed
            ok &= ~tensordict.get(self.keys.grasp_rejected).reshape(n)
        failed = self._failed_grasps if self._failed_grasps is not None and len(self._failed_grasps) == n else [[] for _ in range(n)]
        failed = [[] if bool(ok[b]) else (failed[b] + [last[b]])[-self.avoid_memory:] for b in range(n)]
        self._failed_grasps = failed
        return failed

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        gk, pk, ok = self.keys.images
        g, p, o = tensordict.get(gk), tensordict.get(pk), tensordict.get(ok)
        lead = tensordict.batch_size
        flat = [t.reshape(-1, *t.shape[-3:]) for t in (g, p, o)]
        fine = None
        if ((self.align_place or self.goal_prior > 0)
                and all(k in tensordict.keys(include_nested=True) for k in self.keys.fine_images)):
            fine = [t.reshape(-1, *t.shape[-3:]) for t in (tensordict.get(k) for k in self.keys.fine_images)]
        avoid = self._avoided_grasps(tensordict, flat[0].shape[0])
        plans = [self.plan(flat[0][b], flat[1][b], flat[2][b], fine_images=None if fine is None else tuple(f[b] for f in fine),
                           avoid=avoid[b]) for b in range(flat[0].shape[0])]
        if self.avoid_failed_grasp > 0:
            self._last_grasps = [tuple(float(v) for v in pl["grasp_pose"][:2]) for pl in plans]
        self.last = plans if self.keep_maps else None

        def stack(name, tail):
            return torch.stack([pl[name] for pl in plans]).reshape(tuple(lead) + tuple(tail)).clone()

        gpk, gprk, ppk = self.keys.actions
        tensordict.set(gpk, stack("grasp_pose", (4,)))
        tensordict.set(gprk, stack("grasp_primitive", ()))
        tensordict.set(ppk, stack("place_pose", (4,)))
        for key, name in zip(self.keys.infos, ("psi", "xi_p", "xi", "score")):
            tensordict.set(key, stack(name, (1,)))
        if all("place_rise" in pl for pl in plans):
            tensordict.set(self.keys.place_rise, stack("place_rise", (1,)))
        return tensordict
