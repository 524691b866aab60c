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
    >>> from torchrl_pp.policy.inference import PickPlacePolicy
    >>> policy = PickPlacePolicy(PickPlaceNets(NetConfig(width=0.25)), rotations=5, num_proposals=10)
    >>> obs = TensorDict({k: torch.rand(1, 110, 110) * 0.02 for k in
    ...                   ("grasp_image", "place_image", "goal_image")}, [])
    >>> out = policy(obs)
    >>> out["action", "grasp_pose"].shape, out["action", "grasp_primitive"].dtype
    (torch.Size([4]), torch.int64)
"""
from __future__ import annotations

import contextlib
import math
from typing import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_pp import geometry as geo
from torchrl_pp.geometry import jaws_inside_bin  # noqa: F401  (re-exported: the one safety rule)
from torchrl_pp.keys import (FINE_GOAL_IMAGE, FINE_GRASP_IMAGE, FINE_PLACE_IMAGE, GOAL_IMAGE, GRASP_IMAGE,
                             GRASP_POSE, GRASP_PRIMITIVE, GRASP_REJECTED, GRASP_SUCCESS, PLACE_IMAGE, PLACE_POSE, PLACE_RISE)
from torchrl_pp.nets.folding import fold_batchnorm

__all__ = [
    "PickPlacePolicy",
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
JAW_THICKNESS = geo.FINGER_THICKNESS + 0.002  # m: the env's fingers plus a 2 mm margin
JAW_LENGTH = geo.FINGER_WIDTH          # m: finger extent across the closing direction

# Diagnostics the policy writes next to the action (root keys, shape (1,), float32).
PSI = "psi"                            # grasp reward sigmoid of the chosen grasp
XI_P = "xi_p"                          # Place-NN pre-estimate of the chosen place
XI = "xi"                              # Merge-NN place reward of the chosen pair
PICK_PLACE_SCORE = "pick_place_score"  # psi * xi of the chosen pair

# m: grasps tried by ``align_candidates`` lie at least this far apart, so that each try is another
# object or another part of a long one (the objects are 25-62 mm across).
ALIGN_CANDIDATE_SPACING = 0.015

SELECTIONS = ("greedy", "sample", "random")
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
                    **jaw_kwargs) -> torch.Tensor:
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
                    opening: float = max(DEFAULT_OPENINGS), **jaw_kwargs) -> torch.Tensor:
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

    The inference options of ours and the paper's choices among them (proposals, selection, re-ranking,
    alignment, goal prior, avoided grasps) are also one :class:`~torchrl_pp.config.profile.Profile`:
    ``PickPlacePolicy.from_profile(nets, "full")`` (:meth:`from_profile`) takes them from it, in mm and degrees;
    the keywords below stay for code that sets them one by one (the training loop does).

    Args:
        nets: a :class:`~torchrl_pp.nets.PickPlaceNets` (or any module with ``grasp``,
            ``place``, ``merge`` FCNN-like nets: ``trunk``/``reward``/``embedding``,
            ``stride``, ``window``, ``trunk_window``).
        rotations: number of angles (``geometry.default_rotations``) or a 1-D tensor of them.
        place_rotations: the place's own angles: a count over the full turn
            (``geometry.full_turn_rotations``) or a 1-D tensor; ``None`` or 0: the grasp's
            (the paper). With the half turn, a grasp followed by a place turns the object by at most
            160 deg either way, and by one 160 deg window of turns for a given grasp, which
            leaves most goal orientations of an object without symmetry out of reach.
        num_proposals: ``N`` grasps and ``N`` places (200). ``1`` is the paper's "separated"
            baseline: with ``selection="greedy"`` it takes the best grasp and the best place
            independently (top-1, no sampling).
        alpha: proposal sharpness, ``p ∝ psi^alpha`` (6).
        selection: ``"greedy"`` (argmax ``psi * xi``), ``"sample"`` (∝ ``psi * xi``) or
            ``"random"`` (uniform over the ``N x N`` pairs). A plain attribute: an
            exploration module may switch it between calls.
        exploration: ``None``; ``"random"`` (uniformly random safe grasp, primitive and place,
            the nets are not run); ``"random_grasp"`` / ``"random_place"`` (that half uniformly
            random, the other from the nets and the Merge NN). A plain attribute too.
        fast: the exact fast path (module docstring) or the dense reference.
        precision: ``"float32"`` or ``"bfloat16"`` (autocast on the fast path's convolutions).
        openings: pre-shaped gripper openings in metres, one per primitive.
        place_opening: opening used for the place safety check (the gripper opens to
            release); default the largest opening (conservative).
        jaw_thickness, jaw_length: jaw extent outside the opening and across it (m).
        bin_half_size: half inner side of the bin (m).
        mask_unsafe: exclude unsafe cells (the fast path's saving 1 needs it).
        pixel_size: metres per pixel of the images.
        generator: a ``torch.Generator`` for all randomness (``None``: global RNG).
        keep_maps: keep the maps and proposals of the last call in :attr:`last` (for
            :mod:`torchrl_pp.record.pictures`).
        buckets: fast path: rotations are batched in this many groups of similar
            safe-cell box shape (a speed knob only; the result does not depend on it).
        rerank_top: greedy selection only: the ``K`` best pairs by ``psi * xi`` are scored
            again by the nets' Window Match NN (``nets.match``, ours), on the three windows
            cut from the rotated canvases, and the best by ``log psi + w log xi + log xi_w``
            is taken (0: off, the paper).
        rerank_merge_weight: ``w`` above (0: xi_w replaces xi for those pairs; 1: both count).
        align_place: greedy selection only: refine the chosen place pose by laying the grasp
            image's heights onto the object the goal adds (:mod:`torchrl_pp.policy.place_alignment`,
            ours); the nets' own place stays in the plan as ``planned_place_pose``, and
            ``place_rise_key`` gets how much higher the goal shows the object than the grasp image
            (NaN where the fit failed), which a guarded place expects (``PickPlaceEnv(place_search=)``).
        align_turn_deg: that search's half width in turn about the nets' (180: every turn).
            Where the tensordict also holds the three ``fine_*_image_key`` images (a camera's picture
            before it is scaled to the nets', e.g. ``PickPlaceEnv(fine_images=3)``), the alignment
            reads those: their pixel is the nets' times ``H / H_fine``.
        align_candidates: with ``align_place``, the grasps tried in all: where the chosen pair's fit
            fails the alignment's check, the next grasps in the ranking (each with its best place,
            ``ALIGN_CANDIDATE_SPACING`` apart) are aligned in turn and the first that fits is taken
            (1: the chosen pair always, aligned or not; ours).
        avoid_failed_grasp: after a failed grasp (the observation's ``grasp_success_key`` false, or its
            ``grasp_rejected_key`` true where it has one: the cell set another object back,
            ``PickPlaceEnv(reject_mismatch=...)`` or ``reject_height``), no
            grasp is chosen within this distance (m) of the last one (0: off, the paper; ours). Why: a
            failed grasp often leaves a pile as it was, so the next picture is nearly the same and the
            nets choose a like grasp again. The policy remembers each batch entry's last grasp until
            :meth:`forget` (call it at a new scene; the evaluation does; after a swap of the bins that
            follows the env's ``max_failed_grasps`` failures in a row, one spot of the new grasp bin is
            avoided once).
        avoid_memory: with ``avoid_failed_grasp``, how many of the failed grasps since the last
            successful one are kept away from (1: the last one only; more: a try that sets several
            wrong objects back does not return to the first).
        goal_prior: the grasps are kept within this distance (m) of where the goal's object lies in the grasp
            image by its heights (0: off, the paper; ours): the goal minus the place image matched over
            rotations, its object's pixels only (:func:`torchrl_pp.policy.goal_match.goal_matches`, on the fine
            pictures where the tensordict holds them), and the nets choose among the grasps there. Of the
            ``goal_prior_matches`` best matches the first is taken that no failed grasp remembered by
            ``avoid_failed_grasp`` lies within this distance of and that leaves a safe grasp; none: no prior.
            Not in exploration. Why: in a pile the nets often choose another object than the goal's, above
            all for a goal set into a board that they never trained on, while the goal's object's heights
            pick it out (the module's figures).
        goal_prior_matches: the matches tried in turn (each at least ``goal_prior`` from the others).
        *_key: tensordict keys read and written.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_pp.nets import PickPlaceNets, NetConfig
        >>> policy = PickPlacePolicy(PickPlaceNets(NetConfig(width=0.25)), rotations=3, num_proposals=4)
        >>> obs = TensorDict({k: torch.rand(2, 1, 110, 110) * 0.02 for k in
        ...                   ("grasp_image", "place_image", "goal_image")}, [2])
        >>> out = policy(obs)
        >>> out["action", "place_pose"].shape, out["pick_place_score"].shape
        (torch.Size([2, 4]), torch.Size([2, 1]))
        >>> policy.selection = "sample"; policy.exploration = "random"
        >>> policy(obs)["action", "grasp_primitive"].shape
        torch.Size([2])
    """

    def __init__(
        self,
        nets,
        *,
        rotations: int | torch.Tensor = 37,
        place_rotations: int | torch.Tensor | None = None,
        num_proposals: int = 200,
        alpha: float = 6.0,
        selection: str = "greedy",
        exploration: str | None = None,
        fast: bool = True,
        precision: str = "float32",
        openings: Sequence[float] = DEFAULT_OPENINGS,
        place_opening: float | None = None,
        jaw_thickness: float = JAW_THICKNESS,
        jaw_length: float = JAW_LENGTH,
        bin_half_size: float = geo.BIN_HALF_SIZE,
        mask_unsafe: bool = True,
        pixel_size: float = geo.PIXEL_SIZE,
        generator: torch.Generator | None = None,
        keep_maps: bool = False,
        buckets: int = 4,
        rerank_top: int = 0,
        rerank_merge_weight: float = 0.0,
        align_place: bool = False,
        align_turn_deg: float = 180.0,
        align_candidates: int = 1,
        avoid_failed_grasp: float = 0.0,
        avoid_memory: int = 1,
        goal_prior: float = 0.0,
        goal_prior_matches: int = 3,
        grasp_image_key=GRASP_IMAGE,
        place_image_key=PLACE_IMAGE,
        goal_image_key=GOAL_IMAGE,
        fine_grasp_image_key=FINE_GRASP_IMAGE,
        fine_place_image_key=FINE_PLACE_IMAGE,
        fine_goal_image_key=FINE_GOAL_IMAGE,
        grasp_pose_key=GRASP_POSE,
        grasp_primitive_key=GRASP_PRIMITIVE,
        place_pose_key=PLACE_POSE,
        place_rise_key=PLACE_RISE,
        psi_key=PSI,
        xi_p_key=XI_P,
        xi_key=XI,
        score_key=PICK_PLACE_SCORE,
        grasp_success_key=GRASP_SUCCESS,
        grasp_rejected_key=GRASP_REJECTED,
    ):
        super().__init__()
        self.nets = nets
        self.angles = geo.default_rotations(rotations) if isinstance(rotations, int) else torch.as_tensor(rotations).float()
        if place_rotations is None or (isinstance(place_rotations, int) and place_rotations == 0):
            self.place_angles = self.angles
        elif isinstance(place_rotations, int):
            self.place_angles = geo.full_turn_rotations(place_rotations)
        else:
            self.place_angles = torch.as_tensor(place_rotations).float()
        self.num_proposals = int(num_proposals)
        self.alpha = float(alpha)
        self.selection = selection
        self.exploration = exploration
        self.fast = fast
        if precision not in ("float32", "bfloat16"):
            raise ValueError(f"precision must be float32 or bfloat16, got {precision!r}")
        self.precision = precision
        self.openings = tuple(float(o) for o in openings)
        primitives = getattr(getattr(nets, "config", None), "primitives", len(self.openings))
        if len(self.openings) != primitives:
            raise ValueError(f"{len(self.openings)} openings for {primitives} grasp primitives")
        self.place_opening = float(max(self.openings) if place_opening is None else place_opening)
        self.jaw_kwargs = dict(jaw_thickness=jaw_thickness, jaw_length=jaw_length, bin_half_size=bin_half_size)
        self.mask_unsafe = mask_unsafe
        self.pixel_size = pixel_size
        self.generator = generator
        self.keep_maps = keep_maps
        self.buckets = int(buckets)
        self.rerank_top = int(rerank_top)
        self.rerank_merge_weight = float(rerank_merge_weight)
        if self.rerank_top < 0:
            raise ValueError(f"rerank_top must be >= 0, got {rerank_top}")
        self.align_place = bool(align_place)
        self.align_turn_deg = float(align_turn_deg)
        if not 0.0 <= self.align_turn_deg <= 180.0:
            raise ValueError(f"align_turn_deg must be in [0, 180], got {align_turn_deg}")
        self.align_candidates = int(align_candidates)
        if self.align_candidates < 1:
            raise ValueError(f"align_candidates must be >= 1, got {align_candidates}")
        self.avoid_failed_grasp = float(avoid_failed_grasp)
        if self.avoid_failed_grasp < 0:
            raise ValueError(f"avoid_failed_grasp must be >= 0 (0: off), got {avoid_failed_grasp}")
        if int(avoid_memory) < 1:
            raise ValueError(f"avoid_memory must be >= 1 (the failed grasps kept away from), got {avoid_memory}")
        self.avoid_memory = int(avoid_memory)
        self.goal_prior = float(goal_prior)
        if self.goal_prior < 0:
            raise ValueError(f"goal_prior must be >= 0 (0: off), got {goal_prior}")
        if int(goal_prior_matches) < 1:
            raise ValueError(f"goal_prior_matches must be >= 1, got {goal_prior_matches}")
        self.goal_prior_matches = int(goal_prior_matches)
        self._last_grasps: list | None = None  # (x, y) of each batch entry's last grasp, for avoid_failed_grasp
        self._failed_grasps: list | None = None  # each entry's failed grasps since its last success
        self.grasp_success_key = grasp_success_key
        self.grasp_rejected_key = grasp_rejected_key
        if self.rerank_top and getattr(nets, "match", None) is None:
            raise ValueError("rerank_top needs nets with a Window Match NN (NetConfig(window_match=True))")
        self.last: list[dict] | None = None
        self._mask_cache: dict = {}
        self.image_keys = (grasp_image_key, place_image_key, goal_image_key)
        self.fine_image_keys = (fine_grasp_image_key, fine_place_image_key, fine_goal_image_key)
        self.action_keys = (grasp_pose_key, grasp_primitive_key, place_pose_key)
        self.place_rise_key = place_rise_key
        self.info_keys = (psi_key, xi_p_key, xi_key, score_key)
        self.in_keys = list(self.image_keys)
        self.out_keys = list(self.action_keys) + list(self.info_keys)

    @classmethod
    def from_profile(cls, nets, profile=None, **kwargs) -> "PickPlacePolicy":
        """A policy acting as ``profile`` says (:class:`~torchrl_pp.config.profile.Profile`, a shipped name such as
        ``"full"``, a YAML file or a dict of fields; ``None``: the paper's cell); ``kwargs`` are the other
        keywords (``rotations``, ``generator``, ...) and override the profile's.

        The profile's ``None`` fields (``proposals``, ``place_rotations``, ``rerank_top``,
        ``rerank_merge_weight``) keep this class's defaults; :meth:`Profile.resolve
        <torchrl_pp.config.profile.Profile.resolve>` sets them from a model's recipe. The cell's options go to
        :meth:`PickPlaceEnv.from_profile <torchrl_pp.envs.PickPlaceEnv.from_profile>` with the same profile.

        Examples:
            >>> from torchrl_pp.nets import PickPlaceNets, NetConfig
            >>> policy = PickPlacePolicy.from_profile(PickPlaceNets(NetConfig(width=0.25)), "aligned", rotations=3)
            >>> policy.align_place, policy.align_candidates, policy.goal_prior
            (True, 8, 0.0)
        """
        from torchrl_pp.config.profile import load_profile

        return cls(nets, **{**load_profile(profile).policy_kwargs(), **kwargs})

    # -- masks ---------------------------------------------------------------------------------

    def masks(self, size: int):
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
        best pair's flat index, best first. ``matches``: ``goal_prior``'s spots, tried in turn."""
        if self.selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {SELECTIONS}, got {self.selection!r}")
        if self.exploration not in EXPLORATIONS:
            raise ValueError(f"exploration must be one of {EXPLORATIONS}, got {self.exploration!r}")
        gen = self.generator
        size = grasp_image.shape[-1]
        gmask, pmask = self.masks(size)
        if self.avoid_failed_grasp > 0:
            for xy in avoid or ():
                gmask = gmask & ~self._grasp_cells_near(size, gmask.shape, xy, self.avoid_failed_grasp)[:, None]
        N, out = self.num_proposals, {}
        if matches is not None:
            out["goal_match"] = torch.full((2,), math.nan)
            for xy in matches:  # the first match with a safe grasp near it
                near = gmask & self._grasp_cells_near(size, gmask.shape, xy, self.goal_prior)[:, None]
                if near.any():
                    gmask, out["goal_match"] = near, torch.tensor(xy, dtype=torch.float32)
                    break
        A, P, hg, wg = gmask.shape
        Ap, hp, wp = pmask.shape
        gnet, pnet, mnet = self.nets.grasp, self.nets.place, self.nets.merge

        if self.exploration == "random":  # the paper's initial random data collection: no nets
            gi = gumbel_topk(torch.where(gmask.flatten(), 0.0, -math.inf), 1, generator=gen)
            pi = gumbel_topk(torch.where(pmask.flatten(), 0.0, -math.inf), 1, generator=gen)
            nan = torch.full((1,), math.nan)
            return self._finish(grasp_image, place_image, gi[0], pi[0], (A, P, hg, wg), (Ap, hp, wp),
                                nan, nan, nan, nan, out), None

        gcanvas = geo.rotate_images(grasp_image[None].float(), self.angles, pixel_size=self.pixel_size)[0]
        pg = torch.cat([place_image, goal_image], 0)[None].float()
        pcanvas = geo.rotate_images(pg, self.place_angles, pixel_size=self.pixel_size)[0]

        with self._autocast():
            if self.fast:
                gnet_f, pnet_f, mnet_f = self._folded()
                glog, gfeats = self._fast_maps(gnet_f, gcanvas, gmask.any(1), P, self.buckets)
                plog, pfeats = self._fast_maps(pnet_f, pcanvas, pmask, 1, self.buckets)
                plog = plog[:, 0]
            else:
                gnet_f, pnet_f, mnet_f = gnet, pnet, mnet
                glog, gemb = self._dense_maps(gnet, gcanvas)
                plog, pemb = self._dense_maps(pnet, pcanvas)
                plog = plog[:, 0]
        glog = torch.where(gmask, glog, -math.inf)
        plog = torch.where(pmask, plog, -math.inf)

        # Proposals ∝ psi^alpha, xi_p^alpha (log-space); uniform for a random half.
        separated = N == 1 and self.selection == "greedy"
        g_lp = torch.where(gmask, 0.0, -math.inf) if self.exploration == "random_grasp" else self.alpha * F.logsigmoid(glog)
        p_lp = torch.where(pmask, 0.0, -math.inf) if self.exploration == "random_place" else self.alpha * F.logsigmoid(plog)
        ng = 1 if self.exploration == "random_grasp" else N
        np_ = 1 if self.exploration == "random_place" else N
        # Separated (N=1, greedy): the best cell, ranked by the logit itself (sigmoid saturates).
        g_top = separated and self.exploration != "random_grasp"
        p_top = separated and self.exploration != "random_place"
        gi = gumbel_topk(glog.flatten() if g_top else g_lp.flatten(), ng, generator=gen, noise=not g_top)
        pi = gumbel_topk(plog.flatten() if p_top else p_lp.flatten(), np_, generator=gen, noise=not p_top)
        gcells = torch.stack(torch.unravel_index(gi, (A, P, hg, wg)), -1)  # (n, 4) a, p, r, c
        pcells = torch.stack(torch.unravel_index(pi, (Ap, hp, wp)), -1)     # (n, 3) a, r, c

        with self._autocast():
            if self.fast:
                # Primitives share a cell's embedding: compute each (a, r, c) once.
                ucells, inv = torch.unique(gcells[:, [0, 2, 3]], dim=0, return_inverse=True)
                zg = self._fast_embeddings(gnet_f, gfeats, ucells)[inv]
                zp = self._fast_embeddings(pnet_f, pfeats, pcells)
            else:
                zg = gemb[gcells[:, 0], :, gcells[:, 2], gcells[:, 3]]
                zp = pemb[pcells[:, 0], :, pcells[:, 1], pcells[:, 2]]
            merge = mnet_f(zg[:, None, :], zp[None, :, :])[..., 0].float()  # (n_g, n_p)

        psi = torch.sigmoid(glog.flatten()[gi])  # (n_g,)
        score = psi[:, None] * torch.sigmoid(merge)
        flat = score.flatten()
        if self.selection == "greedy":
            # log(psi * xi) in float64: float32 psi * xi rounds to exactly 1.0 for confident
            # pairs, and ties would then be broken by float noise.
            log_score = F.logsigmoid(glog.flatten()[gi].double())[:, None] + F.logsigmoid(merge.double())
            ranked = torch.argsort(log_score.flatten(), descending=True, stable=True)
            if self.rerank_top:  # its pairs first, in its order; the rest by psi * xi
                top = self._rerank(log_score, merge, glog.flatten()[gi], gcanvas, pcanvas, gcells, pcells, out)
                ranked = torch.cat([top, ranked[~torch.isin(ranked, top)]])
            k = int(ranked[0])
        elif self.selection == "sample":
            k = int(torch.multinomial(flat.double().clamp_min(0) + 1e-300, 1, generator=gen))
        else:
            k = int(torch.randint(flat.numel(), (1,), generator=gen))
        if self.keep_maps:
            out.update(grasp_logits=glog, place_logits=plog, grasp_proposals=gcells, place_proposals=pcells,
                       merge_logits=merge, angles=self.angles.clone(), place_angles=self.place_angles.clone())

        def pair(k: int, into: dict) -> dict:  # the plan of the flat pair index k
            i, j = divmod(k, score.shape[1])
            return self._finish(grasp_image, place_image, gi[i], pi[j], (A, P, hg, wg), (Ap, hp, wp),
                                psi[i:i + 1], torch.sigmoid(plog.flatten()[pi[j]]).view(1),
                                torch.sigmoid(merge[i, j]).view(1), score[i, j].view(1), into)

        ranking = None
        if self.selection == "greedy" and self.align_place and self.align_candidates > 1:
            # each grasp proposal's best pair, in the pairs' order
            order = torch.arange(ranked.numel())
            first = torch.full((score.shape[0],), ranked.numel()).scatter_reduce(0, ranked // score.shape[1], order, "amin")
            ranking = (lambda k: pair(k, {}), ranked[first[first < ranked.numel()].sort().values])
        return pair(k, out), ranking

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
                or self.grasp_success_key not in tensordict.keys(include_nested=True)):
            self._failed_grasps = None
            return [[] for _ in range(n)]
        ok = tensordict.get(self.grasp_success_key).reshape(n).clone()
        if self.grasp_rejected_key in tensordict.keys(include_nested=True):  # set back: as good as failed
            ok &= ~tensordict.get(self.grasp_rejected_key).reshape(n)
        failed = self._failed_grasps if self._failed_grasps is not None and len(self._failed_grasps) == n else [[] for _ in range(n)]
        failed = [[] if bool(ok[b]) else (failed[b] + [last[b]])[-self.avoid_memory:] for b in range(n)]
        self._failed_grasps = failed
        return failed

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        gk, pk, ok = self.image_keys
        g, p, o = tensordict.get(gk), tensordict.get(pk), tensordict.get(ok)
        lead = tensordict.batch_size
        flat = [t.reshape(-1, *t.shape[-3:]) for t in (g, p, o)]
        fine = None
        if ((self.align_place or self.goal_prior > 0)
                and all(k in tensordict.keys(include_nested=True) for k in self.fine_image_keys)):
            fine = [t.reshape(-1, *t.shape[-3:]) for t in (tensordict.get(k) for k in self.fine_image_keys)]
        avoid = self._avoided_grasps(tensordict, flat[0].shape[0])
        plans = [self.plan(flat[0][b], flat[1][b], flat[2][b], fine_images=None if fine is None else tuple(f[b] for f in fine),
                           avoid=avoid[b]) for b in range(flat[0].shape[0])]
        if self.avoid_failed_grasp > 0:
            self._last_grasps = [tuple(float(v) for v in pl["grasp_pose"][:2]) for pl in plans]
        self.last = plans if self.keep_maps else None

        def stack(name, tail):
            return torch.stack([pl[name] for pl in plans]).reshape(tuple(lead) + tuple(tail)).clone()

        gpk, gprk, ppk = self.action_keys
        tensordict.set(gpk, stack("grasp_pose", (4,)))
        tensordict.set(gprk, stack("grasp_primitive", ()))
        tensordict.set(ppk, stack("place_pose", (4,)))
        for key, name in zip(self.info_keys, ("psi", "xi_p", "xi", "score")):
            tensordict.set(key, stack(name, (1,)))
        if all("place_rise" in pl for pl in plans):
            tensordict.set(self.place_rise_key, stack("place_rise", (1,)))
        return tensordict
