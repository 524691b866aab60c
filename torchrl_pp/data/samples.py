"""The paper's training-sample types (Berscheid et al. 2020, §III-C) as replay-buffer transforms.

A stored transition is one pick-and-place action (see :mod:`torchrl_pp.keys`): the three
before-images, the executed grasp and place poses, and under ``"next"`` the place result,
grasp success and the place bin's episode id and step. A *training sample* is the triple of
32x32 gripper-frame windows the three nets read (:data:`~torchrl_pp.keys.GRASP_WINDOW`,
:data:`~torchrl_pp.keys.PLACE_WINDOW`, :data:`~torchrl_pp.keys.TARGET_WINDOW`) plus its
labels. Each sample type below is one :class:`~torchrl.envs.transforms.Transform` that maps
a batch of transitions to a batch of samples of that type, *at sample time*: TorchRL's replay
buffers call ``forward`` when sampling (and ``inv`` when extending, which these do not use),
so the transitions are stored once and every epoch sees freshly drawn negatives.

All windows are cut with :func:`torchrl_pp.geometry.crop_windows` at the executed pose (the
grasp window at the grasp pose of the grasp image, the place windows at the place pose), so
training and fully-convolutional inference see the same pixels.

Every transform writes, for each transition of its input batch (it never changes the batch
size, so it can sit inside a :class:`~torchrl.data.TensorDictReplayBuffer`):

* ``grasp_window``, ``grasp_label`` (grasp success), ``primitive``: the Grasp NN's sample;
* ``place_window``, ``target_window``, ``contrastive_label`` (the NCE class ``C``);
* ``sample_type`` (a :class:`~torchrl_pp.keys.SampleType`) and ``log_p`` (``log p(i)`` of
  eq. 1, the transform's :attr:`log_p`; :class:`torchrl_pp.data.buffer.TrainingSampler` sets it to the
  log of the type's share of the batch);
* :data:`~torchrl_pp.keys.GRASP_VALID`: whether the sample may train the Grasp NN: a grasp
  was tried (an action the env refused, ``action_safe`` False, tried none);
* :data:`PLACE_VALID`: whether the sample may train the Place and Merge NN: only samples of
  successful grasps do (paper: the place reward is conditioned on the grasped object), and
  a type whose definition cannot be met for a transition (no later step in the bin episode
  for further hindsight, a goal removed by confident learning) marks it invalid instead of
  dropping it, because a buffer transform must keep the batch size. The loss masks on it.

Types that need *other* transitions (further hindsight, other hindsight) read them from a
``source``: a TorchRL storage, a replay buffer or a plain TensorDict of transitions, through
a :class:`TransitionIndex` that several transforms can share.

Examples:
    >>> import torch
    >>> from torchrl_pp.data.samples import HindsightSample
    >>> from tensordict import TensorDict
    >>> n = 8  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
    >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
    >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
    >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
    ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
    ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
    ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
    >>> out = HindsightSample()(data.clone())
    >>> out["target_window"].shape, out["contrastive_label"].unique().tolist()
    (torch.Size([8, 1, 32, 32]), [1.0])
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform

from torchrl_pp import geometry
from torchrl_pp import keys as K
from torchrl_pp.keys import SampleType

if TYPE_CHECKING:
    from torchrl.data import ReplayBuffer, Storage

__all__ = [
    "PLACE_VALID",
    "TRAINING_KEYS",
    "SampleTransform",
    "HindsightSample",
    "FurtherHindsightSample",
    "NegativeForesightSample",
    "AugmentedHindsightSample",
    "GoalSample",
    "OtherHindsightSample",
    "OtherGraspSample",
    "PartneredSample",
    "GraspOnlySample",
    "GraspJiggleSample",
    "TurnJiggleSample",
    "TransitionIndex",
    "sample_jiggle",
    "placed_footprint",
    "placed_object_kept",
    "transition_key",
    "type_log_p",
    "SAMPLE_TRANSFORMS",
    "require",
    "scalars",
    "make_generator",
]

#: (1,) bool: the sample trains the Place and Merge NN (successful grasp, definition met).
PLACE_VALID = K.PLACE_VALID

#: The keys every sample transform writes (the mixer keeps only these, plus ``"index"``).
TRAINING_KEYS = (
    K.GRASP_WINDOW, K.PLACE_WINDOW, K.TARGET_WINDOW, K.GRASP_LABEL, K.CONTRASTIVE_LABEL,
    K.SAMPLE_TYPE, K.LOG_P, K.PRIMITIVE, PLACE_VALID, K.GRASP_VALID,
)


# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------

def _crop(images: torch.Tensor, poses: torch.Tensor, size: int) -> torch.Tensor:
    if images.shape[0] == 0:
        return images.new_zeros(0, images.shape[1], size, size)
    return geometry.crop_windows(images.float(), poses.float(), size=size)


def require(td: TensorDictBase, key: NestedKey) -> torch.Tensor:
    """``td.get(key)``, raising a clear KeyError (tensordict 0.15's ``get`` returns None)."""
    v = td.get(key, None)
    if v is None:
        raise KeyError(f"missing key {key!r}; present: {sorted(map(str, td.keys(True, True)))} (rename with set_keys)")
    return v


def scalars(t: torch.Tensor) -> torch.Tensor:
    """Batch-of-scalars view: ``(B,)`` from ``(B,)`` or ``(B, 1)``."""
    return t.reshape(t.shape[0], -1)[:, 0]


_req, _flat = require, scalars


def check_share(name: str, value) -> float:
    """``value`` as a float if it is a share in [0, 1], else a ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a share in [0, 1], got {value!r}")
    return float(value)


def make_generator(seed: int | None) -> torch.Generator | None:
    """A ``torch.Generator`` seeded with ``seed``, or ``None`` (torch's global stream) for ``None``."""
    if seed is None:
        return None
    g = torch.Generator()
    g.manual_seed(int(seed))
    return g


_generator = make_generator



#: m: a pixel of the place window this much higher after the place than before belongs to what was placed.
PLACED_STEP = 0.003
#: m: a placed pixel still shows the object in a later picture when it differs from the result by less.
KEPT_TOLERANCE = 0.003
#: share of the placed pixels a later picture must keep for the object to count as still in place.
KEPT_SHARE = 0.8
#: pixels a place must add at its pose to have put an object there (the smallest object, a screw lying down,
#: adds about 50; a few pixels are an object that landed elsewhere, seen at the window's edge, or noise).
PLACED_MIN_PIXELS = 16


def placed_footprint(before: torch.Tensor, result: torch.Tensor, *, step: float = PLACED_STEP) -> torch.Tensor:
    """The pixels a place added: ``(B, H, W)`` bool where channel 0 rose by more than ``step``.

    Windows ``(B, C, H, W)`` cut at the place pose, before and after the action. Where the
    footprint is large enough, its one-pixel erosion is returned instead: the cameras drop pixels
    at height edges at random, so the edge of an object is no reliable part of it.
    """
    raw = (result[:, 0] - before[:, 0]) > step
    eroded = -torch.nn.functional.max_pool2d(-raw.float().unsqueeze(1), 3, 1, 1)[:, 0] > 0.5
    big = eroded.flatten(1).sum(1) >= 4
    return torch.where(big.view(-1, 1, 1), eroded, raw)


def placed_object_kept(before: torch.Tensor, result: torch.Tensor, later: torch.Tensor, *,
                       step: float = PLACED_STEP, tolerance: float = KEPT_TOLERANCE,
                       share: float = KEPT_SHARE) -> torch.Tensor:
    """Whether a later picture still shows the placed object where it was placed, ``(B,)`` bool.

    The further-hindsight test (paper §III-C: the object placed by an action, seen in a *later*
    state of the same bin): at least ``share`` of the place's footprint
    (:func:`placed_footprint`) keeps the result's height within ``tolerance``. Only the
    pictures are read, so a real cell's data is checked the same way. A place that added
    nothing (a failed place, an object that fell elsewhere) or under :data:`PLACED_MIN_PIXELS` keeps nothing.

    Measured on simulator transitions (3 objects, depth noise on): objects still in place keep
    0.84-0.98 of their footprint, objects put back or moved 0-0.46, partly covered ones 0.5-0.65.

    Args:
        before, result, later: ``(B, C, H, W)`` windows at the place pose: the place bin before
            the action, right after it, and at the later step.
        step, tolerance, share: see :data:`PLACED_STEP`, :data:`KEPT_TOLERANCE`, :data:`KEPT_SHARE`.

    Examples:
        >>> import torch
        >>> before = torch.zeros(2, 1, 32, 32)
        >>> result = before.clone(); result[:, 0, 10:20, 10:20] = 0.02
        >>> later = result.clone(); later[1] = 0  # the second object was taken away
        >>> placed_object_kept(before, result, later).tolist()
        [True, False]
    """
    fp = placed_footprint(before, result, step=step)
    area = fp.flatten(1).sum(1)
    kept = (((later[:, 0] - result[:, 0]).abs() < tolerance) & fp).flatten(1).sum(1)
    return (area >= PLACED_MIN_PIXELS) & (kept >= share * area)


_KEY_MIX = -7046029254386353131  # 0x9E3779B97F4A7C15 as a signed int64 (the golden-ratio constant)


def transition_key(bin_episode: torch.Tensor, bin_step: torch.Tensor) -> torch.Tensor:
    """One int64 per ``(bin_episode, bin_step)``: the key that confident learning stores.

    The episode ids span all of int64 (:class:`~torchrl_pp.envs.PickPlaceEnv` draws them at
    random), so the pair is mixed rather than packed: ``episode XOR step * 0x9E3779B97F4A7C15``
    (wrapping). For one step the map is a bijection of the episodes; two pairs of a store
    collide only by chance, about once in 2**64 per pair.

    Examples:
        >>> import torch
        >>> k = transition_key(torch.tensor([5, 5, 6]), torch.tensor([0, 1, 0]))
        >>> len(set(k.tolist()))
        3
    """
    return bin_episode.long() ^ (bin_step.long() * _KEY_MIX)


def type_log_p(sample_type: torch.Tensor, place_valid: torch.Tensor) -> torch.Tensor:
    """Eq. 1's ``log p(i)`` per sample: the log share of its type among the batch's place-valid samples.

    The NCE terms see only the place-valid samples (:data:`PLACE_VALID`), so ``p(i)`` is taken
    over them, not over the whole batch (grasp-only samples and failed grasps count there).
    Samples that are not place-valid get 0 (they enter no NCE term).

    Examples:
        >>> import torch
        >>> t = torch.tensor([0, 0, 3, 3, 6])
        >>> v = torch.tensor([True, True, True, False, False])
        >>> [round(x, 3) for x in type_log_p(t, v).flatten().tolist()]
        [-0.405, -0.405, -1.099, 0.0, 0.0]
    """
    t = _flat(sample_type).long()
    v = _flat(place_valid).bool()
    out = torch.zeros(t.shape[0], 1)
    total = int(v.sum())
    if total == 0:
        return out
    counts = torch.bincount(t[v], minlength=int(t.max()) + 1).float()
    share = counts[t] / total
    out[v, 0] = torch.log(share[v])
    return out


def sample_jiggle(
    n: int,
    *,
    minimum: Sequence[float] = (0.001, 0.001, 0.06),
    mode: Sequence[float] = (0.006, 0.006, 0.32),
    maximum: Sequence[float] = (0.05, 0.05, 1.5),
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Draw ``n`` pose perturbations ``(dx, dy, dtheta)`` for augmented hindsight.

    Each component's magnitude is drawn from a triangular distribution on
    ``[minimum, maximum]`` peaking at ``mode`` (the authors' code: 1 mm / 1 mm / 0.06 rad,
    6 mm / 6 mm / 0.32 rad, 5 cm / 5 cm / 1.5 rad) and gets a random sign. Every component
    is at least its minimum, so each jiggle moves at least 1 mm *and* rotates at least
    0.06 rad = 3.4 deg: stricter than the paper's "at least 1 mm or 3 deg".

    Args:
        n: number of draws.
        minimum, mode, maximum: per-component magnitudes (metres, metres, radians); a
            component with ``maximum == 0`` is not jiggled.
        generator: torch random generator.

    Returns:
        ``(n, 3)`` float32 ``(dx, dy, dtheta)`` in the pose frame.

    Examples:
        >>> j = sample_jiggle(1000)
        >>> bool((j[:, :2].abs() >= 0.001).all()), bool((j[:, 2].abs() >= 0.06).all())
        (True, True)
    """
    if not len(minimum) == len(mode) == len(maximum) == 3:
        raise ValueError(f"need three components (dx, dy, dtheta) each, got {minimum}, {mode}, {maximum}")
    a = torch.tensor(minimum, dtype=torch.float64)
    c = torch.tensor(mode, dtype=torch.float64)
    b = torch.tensor(maximum, dtype=torch.float64)
    if not bool(((a <= c) & (c <= b)).all()):
        raise ValueError(f"need minimum <= mode <= maximum, got {minimum}, {mode}, {maximum}")
    u = torch.rand(n, 3, generator=generator, dtype=torch.float64)
    width = (b - a).clamp_min(1e-12)
    fc = (c - a) / width
    lo = a + torch.sqrt(u * width * (c - a))
    hi = b - torch.sqrt((1 - u) * width * (b - c))
    mag = torch.where(u < fc, lo, hi).clamp(a, b)
    mag = torch.where(b > 0, mag, torch.zeros_like(mag))
    sign = torch.randint(0, 2, (n, 3), generator=generator).to(torch.float64) * 2 - 1
    return (mag * sign).float()


def jiggle_poses(poses: torch.Tensor, jiggle: torch.Tensor) -> torch.Tensor:
    """Apply pose-frame perturbations ``(dx, dy, dtheta)`` to ``(B, 4)`` poses ``x, y, z, theta``.

    The translation is expressed in the pose's own (gripper) frame, so ``dx`` moves along the
    closing direction whatever the pose's angle.
    """
    out = poses.clone().float()
    th = out[:, 3]
    c, s = torch.cos(th), torch.sin(th)
    out[:, 0] = out[:, 0] + c * jiggle[:, 0] - s * jiggle[:, 1]
    out[:, 1] = out[:, 1] + s * jiggle[:, 0] + c * jiggle[:, 1]
    out[:, 3] = th + jiggle[:, 2]
    return out


# ------------------------------------------------------------------------------------------
# access to the other transitions of the store
# ------------------------------------------------------------------------------------------

def _draw_in_range(lo: torch.Tensor, hi: torch.Tensor, values: torch.Tensor,
                   generator: torch.Generator | None) -> torch.Tensor:
    """For each row, ``values[p]`` for a position ``p`` drawn uniformly in ``[lo, hi)`` (-1 where it is empty)."""
    count = hi - lo
    u = torch.rand(count.shape, generator=generator)
    pos = lo + (u * count).long().clamp_max((count - 1).clamp_min(0))
    out = torch.full_like(count, -1)
    ok = count > 0
    out[ok] = values[pos[ok]]
    return out


class TransitionIndex:
    """Column view of the stored transitions, for sample types that pair a transition with others.

    Reads only the small per-transition columns (episode, step, success) to decide which
    transitions can pair, and gathers the images of the chosen partners on demand.

    Args:
        source: a :class:`~torchrl.data.ReplayBuffer`, a TorchRL storage or a
            :class:`~tensordict.TensorDictBase` of transitions (batch dim = transitions).
        bin_episode_key, bin_step_key, grasp_success_key: where the columns live (the
            images, poses and ``action_safe`` are read at the keys of :mod:`torchrl_pp.keys`).

    Examples:
        >>> from torchrl_pp.data.samples import TransitionIndex
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 6  # transitions, bin episodes of 3 actions: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n) // 3, "bin_step": torch.arange(n) % 3}}, [n])
        >>> idx = TransitionIndex(data)
        >>> idx.refresh().later_counts(t_bin=None).tolist()
        [2, 1, 0, 2, 1, 0]
    """

    _SPAN = 1 << 32  # step range per episode in the sort key

    def __init__(
        self,
        source: ReplayBuffer | Storage | TensorDictBase,
        *,
        bin_episode_key: NestedKey = ("next", K.BIN_EPISODE),
        bin_step_key: NestedKey = ("next", K.BIN_STEP),
        grasp_success_key: NestedKey = ("next", K.GRASP_SUCCESS),
    ):
        self.source = source
        self.bin_episode_key = bin_episode_key
        self.bin_step_key = bin_step_key
        self.grasp_success_key = grasp_success_key
        self.action_safe_key: NestedKey = ("next", K.ACTION_SAFE)
        self.place_image_key: NestedKey = K.PLACE_IMAGE
        self.result_image_key: NestedKey = ("next", K.RESULT_IMAGE)
        self.goal_image_key: NestedKey = K.GOAL_IMAGE
        self.place_pose_key: NestedKey = K.PLACE_POSE
        self.episode = self.step = self.success = self.safe = None
        self._sorted_key = self._order = None
        self._episodes = torch.zeros(0, dtype=torch.long)
        #: (N,) bool: the place result shows something new at the place pose (an object was put there).
        self.placed = torch.zeros(0, dtype=torch.bool)
        #: (N,) bool: the goal image shows an object (:func:`~torchrl_pp.geometry.shows_object`).
        self.goal_shown = torch.zeros(0, dtype=torch.bool)
        self._derived_key = (torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long))
        # further hindsight's pairs (rows i, j of one bin episode, j later, j's result still showing the object i
        # placed), sorted by i then by the step gap; kept across refreshes like the derived columns
        self._pair_src = self._pair_dst = self._pair_gap = torch.zeros(0, dtype=torch.long)
        self._pair_sorted = torch.zeros(0, dtype=torch.long)
        self._pairs_key = (torch.zeros(0, dtype=torch.long), torch.zeros(0, dtype=torch.long))

    def data(self) -> TensorDictBase:
        """The stored transitions as a (memory-mapped, lazily read) TensorDict."""
        src = self.source
        storage = getattr(src, "storage", None)
        if storage is not None and not isinstance(src, TensorDictBase):
            src = storage  # a replay buffer
        if isinstance(src, TensorDictBase):
            return src.reshape(-1) if len(src.batch_size) > 1 else src
        inner = getattr(src, "_storage", None)  # TorchRL TensorStorage: a TensorDict of memmaps
        if isinstance(inner, TensorDictBase):
            # slicing a memmap TensorDict is a view: nothing is read until indexed
            out = inner[: len(src)]
        else:
            out = src[: len(src)]
        # a batched env's transitions ([N, envs]) are read as one flat list of transitions
        return out.reshape(-1) if len(out.batch_size) > 1 else out

    def __len__(self) -> int:
        return 0 if self.episode is None else self.episode.shape[0]

    def refresh(self) -> "TransitionIndex":
        """Re-read the columns (call after the store was extended).

        Episode ids may be any int64 (the env draws them at random, see
        :class:`~torchrl_pp.envs.PickPlaceEnv`): they are numbered densely here before they
        enter the sort key. The derived columns (:attr:`placed`, :attr:`goal_shown`) are computed
        from the images only for rows that are new or whose key changed since the last refresh.
        """
        td = self.data()
        n = td.shape[0] if len(td.batch_size) else 0
        if n == 0:
            self.episode = self.step = torch.zeros(0, dtype=torch.long)
            self.success = self.safe = torch.zeros(0, dtype=torch.bool)
        else:
            self.episode = _flat(torch.as_tensor(_req(td, self.bin_episode_key))).long().clone()
            self.step = _flat(torch.as_tensor(_req(td, self.bin_step_key))).long().clone()
            self.success = _flat(torch.as_tensor(_req(td, self.grasp_success_key))).bool().clone()
            safe = td.get(self.action_safe_key, None)
            self.safe = (torch.ones(n, dtype=torch.bool) if safe is None
                         else _flat(torch.as_tensor(safe)).bool().clone())
        self._episodes, dense = torch.unique(self.episode, return_inverse=True)
        key = dense * self._SPAN + self.step
        self._sorted_key, self._order = torch.sort(key)
        self._update_derived(td, n)
        return self

    def dense_episode(self, episode: torch.Tensor) -> torch.Tensor:
        """The dense number of stored episode ids (-1 for an id the store does not hold)."""
        episode = episode.long()
        if self._episodes.numel() == 0:
            return torch.full_like(episode, -1)
        pos = torch.searchsorted(self._episodes, episode).clamp_max(self._episodes.numel() - 1)
        return torch.where(self._episodes[pos] == episode, pos, torch.full_like(pos, -1))

    def _update_derived(self, td, n: int) -> None:
        """Per-row facts read from the images, kept across refreshes (recomputed where a row changed)."""
        old_ep, old_st = self._derived_key
        stale = torch.ones(n, dtype=torch.bool)
        m = min(n, old_ep.numel())
        stale[:m] = (old_ep[:m] != self.episode[:m]) | (old_st[:m] != self.step[:m])
        placed = torch.zeros(n, dtype=torch.bool)
        goal = torch.zeros(n, dtype=torch.bool)
        placed[:m], goal[:m] = self.placed[:m], self.goal_shown[:m]
        rows = torch.nonzero(stale).flatten()
        for chunk in rows.split(256):
            if chunk.numel() == 0:
                continue
            part = td[chunk]
            pose = _req(part, self.place_pose_key)
            before = _crop(_req(part, self.place_image_key), pose, geometry.WINDOW)
            result = _crop(_req(part, self.result_image_key), pose, geometry.WINDOW)
            placed[chunk] = placed_footprint(before, result).flatten(1).sum(1) >= PLACED_MIN_PIXELS
            g = part.get(self.goal_image_key, None)
            goal[chunk] = True if g is None else geometry.shows_object(torch.as_tensor(g))
        self.placed, self.goal_shown = placed, goal
        self._derived_key = (self.episode.clone(), self.step.clone())

    def row_of(self, episode: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """The storage row of each (bin episode, step) the store holds (-1 where it holds none)."""
        dense = self.dense_episode(episode)
        key = dense.clamp_min(0) * self._SPAN + step.long()
        if self._sorted_key is None or self._sorted_key.numel() == 0:
            return torch.full_like(key, -1)
        pos = torch.searchsorted(self._sorted_key, key).clamp_max(self._sorted_key.numel() - 1)
        found = (dense >= 0) & (self._sorted_key[pos] == key)
        return torch.where(found, self._order[pos], torch.full_like(pos, -1))

    def _kept_pairs(self) -> None:
        """Bring the further-hindsight pairs up to date with the store (only rows new since the last call).

        A pair is a source row ``i`` (a successful grasp whose place added an object, :attr:`placed`) and a
        row ``j`` of the same bin episode at a later step whose result still shows that object at ``i``'s
        place pose (:func:`placed_object_kept`). Testing every later step once, when it arrives, is what lets
        each further-hindsight sample draw a partner that passes, instead of drawing and testing at random.
        """
        n = len(self)
        old_ep, old_st = self._pairs_key
        stale = torch.ones(n, dtype=torch.bool)
        m = min(n, old_ep.numel())
        stale[:m] = (old_ep[:m] != self.episode[:m]) | (old_st[:m] != self.step[:m])
        keep = (self._pair_src < n) & (self._pair_dst < n)
        keep[keep.clone()] = ~stale[self._pair_src[keep]] & ~stale[self._pair_dst[keep]]
        src, dst = [self._pair_src[keep]], [self._pair_dst[keep]]
        source = self.success & self.placed
        if bool(stale.any()):
            cand_i, cand_j = [], []
            dense = self.dense_episode(self.episode)
            for e in torch.unique(dense[stale]).tolist():
                lo = int(torch.searchsorted(self._sorted_key, torch.tensor(e * self._SPAN)))
                hi = int(torch.searchsorted(self._sorted_key, torch.tensor((e + 1) * self._SPAN)))
                rows = self._order[lo:hi]  # the episode's rows in step order
                a, b = torch.triu_indices(rows.numel(), rows.numel(), offset=1)
                i, j = rows[a], rows[b]
                new = (stale[i] | stale[j]) & source[i] & (self.step[j] > self.step[i])
                cand_i.append(i[new])
                cand_j.append(j[new])
            if cand_i:
                ci, cj = torch.cat(cand_i), torch.cat(cand_j)
                td = self.data()
                place, result = _req(td, self.place_image_key), _req(td, self.result_image_key)
                pose = _req(td, self.place_pose_key)
                for chunk in torch.arange(ci.numel()).split(512):
                    i, j = ci[chunk], cj[chunk]
                    p = torch.as_tensor(pose[i])
                    before = _crop(torch.as_tensor(place[i]), p, geometry.WINDOW)
                    res = _crop(torch.as_tensor(result[i]), p, geometry.WINDOW)
                    later = _crop(torch.as_tensor(result[j]), p, geometry.WINDOW)
                    ok = placed_object_kept(before, res, later)
                    src.append(i[ok])
                    dst.append(j[ok])
        self._pair_src, self._pair_dst = torch.cat(src), torch.cat(dst)
        self._pair_gap = self.step[self._pair_dst] - self.step[self._pair_src]
        key = self._pair_src * self._SPAN + self._pair_gap
        key, order = torch.sort(key)
        self._pair_src, self._pair_dst, self._pair_gap = self._pair_src[order], self._pair_dst[order], self._pair_gap[order]
        self._pair_sorted = key
        self._pairs_key = (self.episode.clone(), self.step.clone())

    def _pair_range(self, rows: torch.Tensor, t_bin: int | None):
        self._kept_pairs()
        gap = self._SPAN - 1 if t_bin is None else int(t_bin)
        base = rows.clamp_min(0) * self._SPAN
        lo = torch.searchsorted(self._pair_sorted, base, right=False)
        hi = torch.searchsorted(self._pair_sorted, base + gap, right=True)
        return lo, torch.where(rows >= 0, hi, lo)

    def kept_counts(self, *, t_bin: int | None, rows: torch.Tensor | None = None) -> torch.Tensor:
        """For each storage row, how many later steps (at most ``t_bin`` later) still show the object it placed."""
        rows = torch.arange(len(self)) if rows is None else rows.long()
        lo, hi = self._pair_range(rows, t_bin)
        return hi - lo

    def draw_kept(self, rows: torch.Tensor, *, t_bin: int | None,
                  generator: torch.Generator | None = None) -> torch.Tensor:
        """For each storage row, a uniformly drawn later row that still shows its object (-1: none)."""
        lo, hi = self._pair_range(rows.long(), t_bin)
        return _draw_in_range(lo, hi, self._pair_dst, generator)

    def _later_range(self, episode: torch.Tensor, step: torch.Tensor, t_bin: int | None):
        """Sorted positions ``[lo, hi)`` of stored steps ``s'`` of ``episode`` with ``step < s' <= step + t_bin``."""
        span = self._SPAN - 1 if t_bin is None else int(t_bin)
        dense = self.dense_episode(episode)
        # an episode the store does not hold has no later steps: its range is empty
        step = torch.where(dense >= 0, step.long(), torch.full_like(step.long(), self._SPAN - 1))
        base = dense.clamp_min(0) * self._SPAN
        lo = torch.searchsorted(self._sorted_key, base + step.long(), right=True)
        hi = torch.searchsorted(self._sorted_key, base + (step.long() + span).clamp_max(self._SPAN - 1), right=True)
        return lo, hi

    def later_counts(self, *, t_bin: int | None, episode: torch.Tensor | None = None,
                     step: torch.Tensor | None = None) -> torch.Tensor:
        """How many stored transitions lie 1..t_bin steps later in the same bin episode."""
        episode = self.episode if episode is None else episode
        step = self.step if step is None else step
        lo, hi = self._later_range(episode, step, t_bin)
        return hi - lo

    def draw_later(self, episode: torch.Tensor, step: torch.Tensor, *, t_bin: int | None,
                   generator: torch.Generator | None = None) -> torch.Tensor:
        """For each (episode, step), a uniformly drawn storage index of a later step (-1: none)."""
        lo, hi = self._later_range(episode, step, t_bin)
        return _draw_in_range(lo, hi, self._order, generator)

    def draw_independent(self, episode: torch.Tensor, *, generator: torch.Generator | None = None,
                         tries: int = 16) -> torch.Tensor:
        """For each row, a storage index of a successful transition of another bin episode (-1: none)."""
        cand = torch.nonzero(self.success, as_tuple=False).flatten()
        out = torch.full(episode.shape, -1, dtype=torch.long)
        if cand.numel() == 0:
            return out
        todo = torch.ones(episode.shape, dtype=torch.bool)
        for _ in range(tries):  # rejection sampling: few rejections unless one episode dominates
            if not bool(todo.any()):
                break
            pick = cand[torch.randint(0, cand.numel(), (int(todo.sum()),), generator=generator)]
            good = self.episode[pick] != episode[todo]
            rows = torch.nonzero(todo, as_tuple=False).flatten()
            out[rows[good]] = pick[good]
            todo[rows[good]] = False
        return out

    def gather(self, index: torch.Tensor, key: NestedKey) -> torch.Tensor:
        """Read one column at storage indices (``index >= 0``); rows with ``-1`` get zeros."""
        col = _req(self.data(), key)
        safe = index.clamp_min(0)
        out = torch.as_tensor(col[safe]).clone()
        if bool((index < 0).any()):
            out[index < 0] = 0
        return out


# ------------------------------------------------------------------------------------------
# the sample types
# ------------------------------------------------------------------------------------------

class SampleTransform(Transform):
    """Base of the sample-type transforms: common keys, the grasp sample and the bookkeeping.

    Subclasses implement :meth:`_place_pair` (place-before window, target window, validity)
    and may override :meth:`eligible`. Keys are configurable with :meth:`set_keys`, like
    TorchRL losses (:class:`_AcceptedKeys` lists them with their defaults).

    Every type can also show a share of its samples *turned by a half turn* (``half_turn``,
    ours, not the paper's): the grasp window and both place windows turned by 180 deg, which
    is cutting them at ``theta + pi``. A parallel gripper is symmetric, so that is the same
    grasp, the same place and the same result, and every label stays as it was. The action
    set covers only a half turn (paper: about -90...90 deg), so without it the Place and Merge
    NN never see a place at ``theta + pi`` relative to its grasp, and an object without a
    symmetry can reach only half of its goal orientations with the grasp that holds it
    (``policy.place_rotations`` gives inference the full turn; measured in ``docs/experiments/2026-12-16-half-turn-offline-phase.md``).

    Args:
        log_p: ``log p(i)`` written to every sample (eq. 1's correction). ``None`` (the default)
            writes NaN, which :class:`~torchrl_pp.objectives.loss.PickPlaceLoss` replaces with the share of
            the sample's type among the batch's place-valid samples (:func:`type_log_p`), so a
            buffer mixing several types gets the right correction without a word.
        window: window side in pixels.
        half_turn: share of samples turned by a half turn at both ends (0: none, and no
            random draw, so the stream of a run without it is unchanged).
        seed: seed of this transform's own random generator (``None``: torch's global one).
    """

    sample_type: SampleType

    @dataclass
    class _AcceptedKeys:
        grasp_image: NestedKey = K.GRASP_IMAGE
        place_image: NestedKey = K.PLACE_IMAGE
        goal_image: NestedKey = K.GOAL_IMAGE
        result_image: NestedKey = ("next", K.RESULT_IMAGE)
        grasp_pose: NestedKey = K.GRASP_POSE
        grasp_primitive: NestedKey = K.GRASP_PRIMITIVE
        place_pose: NestedKey = K.PLACE_POSE
        grasp_success: NestedKey = ("next", K.GRASP_SUCCESS)
        action_safe: NestedKey = ("next", K.ACTION_SAFE)
        bin_episode: NestedKey = ("next", K.BIN_EPISODE)
        bin_step: NestedKey = ("next", K.BIN_STEP)
        grasp_window: NestedKey = K.GRASP_WINDOW
        place_window: NestedKey = K.PLACE_WINDOW
        target_window: NestedKey = K.TARGET_WINDOW
        grasp_label: NestedKey = K.GRASP_LABEL
        contrastive_label: NestedKey = K.CONTRASTIVE_LABEL
        sample_type: NestedKey = K.SAMPLE_TYPE
        log_p: NestedKey = K.LOG_P
        primitive: NestedKey = K.PRIMITIVE
        place_valid: NestedKey = PLACE_VALID
        grasp_valid: NestedKey = K.GRASP_VALID

    def __init__(self, *, log_p: float | None = None, window: int = geometry.WINDOW, half_turn: float = 0.0,
                 seed: int | None = None):
        super().__init__(in_keys=[], out_keys=[])
        self.tensor_keys = self._AcceptedKeys()
        self._sync_keys()
        self.log_p = None if log_p is None else float(log_p)
        self.window = int(window)
        self.half_turn = check_share("half_turn", half_turn)
        self.generator = _generator(seed)

    def set_keys(self, **kwargs: NestedKey | None) -> "SampleTransform":
        """Rename tensordict keys, e.g. ``set_keys(place_image="depth_place")``."""
        names = {f.name for f in fields(self._AcceptedKeys)}
        for k, v in kwargs.items():
            if k not in names:
                raise ValueError(f"{k} is not an accepted key; accepted: {sorted(names)}")
            setattr(self.tensor_keys, k, v if v is not None else getattr(self._AcceptedKeys(), k))
        self._sync_keys()
        return self

    def _sync_keys(self):
        tk = self.tensor_keys
        self.in_keys = [tk.grasp_image, tk.place_image, tk.grasp_pose, tk.grasp_primitive,
                        tk.place_pose, tk.grasp_success]
        self.out_keys = [getattr(tk, k) for k in ("grasp_window", "place_window", "target_window",
                         "grasp_label", "contrastive_label", "sample_type", "log_p", "primitive",
                         "place_valid", "grasp_valid")]

    # -- what subclasses define ------------------------------------------------------------
    def _place_pair(self, td: TensorDictBase):
        """Return ``(place_window, target_window, valid)`` for the batch ``td``."""
        raise NotImplementedError

    def eligible(self, index: TransitionIndex) -> torch.Tensor:
        """Which stored transitions can make a full sample of this type, ``(N,)`` bool.

        :class:`~torchrl_pp.data.buffer.TrainingSampler` draws sources only among these. The default:
        successful grasps (Place and Merge NN train on those only).
        """
        return index.success.clone()

    # -- Transform API ---------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Turn a batch of transitions into samples of this type (written into ``tensordict``).

        Any leading batch shape is accepted (a batched env's ``[N, envs]`` transitions, stored by a
        collector with ``replay_buffer=``): the samples keep it.
        """
        if tensordict.get(self.tensor_keys.sample_type, None) is not None:
            raise ValueError(
                f"{type(self).__name__} got samples another sample-type transform already wrote: a buffer holds "
                "one sample type per transform stack; to mix types use torchrl_pp.data.sample_mix.SampleMix({...}) "
                "or torchrl_pp.data.buffer.TrainingSampler")
        shape = tensordict.batch_size
        if len(shape) == 0:
            raise ValueError(f"{type(self).__name__} needs a batch of transitions, got a TensorDict without a batch "
                             "dimension: unsqueeze(0) it")
        if len(shape) > 1:
            return self.forward(tensordict.reshape(-1)).reshape(shape)
        td = self._write_samples(tensordict)
        if self.half_turn > 0:
            self._turn_half(td)
        return td

    def _turn_half(self, td: TensorDictBase) -> None:
        """Turn a ``half_turn`` share of the samples by 180 deg: every window at ``theta + pi``.

        :func:`~torchrl_pp.geometry.crop_windows`' pixel offsets are symmetric about the pose,
        so the window cut at ``theta + pi`` is the one at ``theta`` flipped along both axes.
        """
        tk = self.tensor_keys
        turned = torch.rand(td.shape[0], generator=self.generator) < self.half_turn
        for key in (tk.grasp_window, tk.place_window, tk.target_window):
            w = td.get(key)
            td.set(key, torch.where(turned.view(-1, 1, 1, 1), w.flip(-2, -1), w))

    def _write_samples(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The samples at the executed poses; the types that change the grasp side extend it."""
        tk = self.tensor_keys
        td = tensordict
        B = td.shape[0]
        gsucc = _flat(_req(td, tk.grasp_success)).bool()
        td.set(tk.grasp_window, _crop(_req(td, tk.grasp_image), _req(td, tk.grasp_pose), self.window))
        td.set(tk.grasp_label, gsucc.float().unsqueeze(-1))
        safe = td.get(tk.action_safe, None)  # a refused action tried no grasp: it is no failed one
        td.set(tk.grasp_valid, torch.ones(B, 1, dtype=torch.bool) if safe is None
               else _flat(safe).bool().unsqueeze(-1))
        td.set(tk.primitive, _flat(_req(td, tk.grasp_primitive)).long())
        place_w, target_w, valid = self._place_pair(td)
        td.set(tk.place_window, place_w)
        td.set(tk.target_window, target_w)
        td.set(tk.contrastive_label, torch.full((B, 1), self.sample_type.label))
        td.set(tk.sample_type, torch.full((B,), int(self.sample_type), dtype=torch.long))
        td.set(tk.log_p, torch.full((B, 1), math.nan if self.log_p is None else self.log_p))
        td.set(tk.place_valid, (valid & gsucc).unsqueeze(-1))
        return td

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict  # nothing to do at extend time: transitions are stored raw

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.forward(tensordict)

    def _hindsight_windows(self, td, poses=None):
        tk = self.tensor_keys
        poses = _req(td, tk.place_pose) if poses is None else poses
        return (_crop(_req(td, tk.place_image), poses, self.window),
                _crop(_req(td, tk.result_image), poses, self.window))

    def extra_repr(self) -> str:
        turn = f", half_turn={self.half_turn}" if self.half_turn else ""
        log_p = "batch" if self.log_p is None else f"{self.log_p:.3f}"
        return f"type={self.sample_type.name}, log_p={log_p}{turn}"


class HindsightSample(SampleTransform):
    """Hindsight (positive, C = 1).

    Paper §III-C: "the real measured pair of (s'_place, s'_{t+1; place}) is the basic positive
    sample in the data distribution": the place-before window and the place-result window,
    both at the executed place pose.

    Its sources are *all* transitions: for a failed grasp the sample still trains the Grasp NN
    (label 0) while :data:`PLACE_VALID` keeps it out of the place terms.

    Examples:
        >>> from torchrl_pp.data.samples import HindsightSample
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 4  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
        >>> s = HindsightSample()(data.clone())
        >>> s["contrastive_label"].flatten().tolist()
        [1.0, 1.0, 1.0, 1.0]
    """

    sample_type = SampleType.HINDSIGHT

    def _place_pair(self, td):
        before, after = self._hindsight_windows(td)
        return before, after, torch.ones(td.shape[0], dtype=torch.bool)

    def eligible(self, index: TransitionIndex) -> torch.Tensor:
        return torch.ones_like(index.success)


class PartneredSample(SampleTransform):
    """Base of the types that pair a transition with *other* stored transitions (its partners).

    Holds the :class:`TransitionIndex` they draw partners from and records, if asked, which
    partner each sample used.

    Args:
        source: the stored transitions (replay buffer, storage, TensorDict) or a shared
            :class:`TransitionIndex`.
        auto_refresh: re-read the source's columns at every call; the mixer switches it off
            and refreshes once per batch.
    """

    def __init__(self, *, source: TransitionIndex | ReplayBuffer | Storage | TensorDictBase | None = None,
                 auto_refresh: bool = True, **kwargs: Any):
        super().__init__(**kwargs)
        self.auto_refresh = auto_refresh
        self.index = source if isinstance(source, TransitionIndex) or source is None else TransitionIndex(source)
        self.partner_key: NestedKey | None = None  # set to a key to record the partner's storage index

    def set_source(self, source: TransitionIndex | ReplayBuffer | Storage | TensorDictBase) -> "PartneredSample":
        self.index = source if isinstance(source, TransitionIndex) else TransitionIndex(source)
        return self

    def _ready_index(self) -> TransitionIndex:
        if self.index is None:
            raise RuntimeError(f"{type(self).__name__} needs a source of transitions (set_source)")
        if self.auto_refresh or self.index.episode is None:
            self.index.refresh()
        return self.index

    def _record_partner(self, td, j: torch.Tensor) -> None:
        if self.partner_key is not None:
            td.set(self.partner_key, j)


class FurtherHindsightSample(PartneredSample):
    """Further hindsight (positive, C = 1).

    Paper §III-C: "If further objects are placed into the same bin for t_bin steps after the
    current pick-and-place action, the images (s'_place, s'_{t+n; place}) for 1 <= n <= t_bin
    are used as positive samples as well."

    For transition ``i`` (bin episode ``e``, step ``s``) the target is the result window of a
    partner ``j`` of the *same* bin episode with ``s < step_j <= s + t_bin``, cut at ``i``'s place
    pose: the object placed by ``i`` seen after the later actions. The target must still show the
    object where ``i`` placed it (:func:`placed_object_kept`): an object toppled and put back,
    moved by a later action or covered is no positive. The index tests every later step once, as it
    arrives (:meth:`TransitionIndex.kept_counts`), so ``j`` is drawn uniformly among the steps that
    pass and every eligible source gives a valid sample; a source with none is not eligible.
    Sources are successful grasps whose result shows something new at the place pose
    (``TransitionIndex.placed``). Here ``n``
    counts the *later actions* (``n = 1``: the result after the next action), so the
    paper's ``s_{t+n}`` with ``n = 1`` is plain hindsight and this type covers its
    ``2 <= n <= t_bin + 1``; time order is ``bin_step``, not storage order.

    Args:
        source: the stored transitions (replay buffer, storage, TensorDict) or a shared
            :class:`TransitionIndex`.
        t_bin: at most this many later actions (``None``: any later step of the episode).
        auto_refresh: re-read the source's columns at every call; the mixer switches it off
            and refreshes once per batch.

    Examples:
        >>> from torchrl_pp.data.samples import FurtherHindsightSample
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 6  # transitions, bin episodes of 3 actions: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n) // 3, "bin_step": torch.arange(n) % 3}}, [n])
        >>> s = FurtherHindsightSample(source=data)(data.clone())
        >>> s["place_valid"].flatten().tolist()  # the last step of each episode has no later one
        [True, True, False, True, True, False]
    """

    sample_type = SampleType.FURTHER_HINDSIGHT

    def __init__(self, *, t_bin: int | None = None, **kwargs: Any):
        super().__init__(**kwargs)
        if t_bin is not None and t_bin < 1:
            raise ValueError("t_bin must be >= 1")
        self.t_bin = t_bin

    def eligible(self, index: TransitionIndex) -> torch.Tensor:
        return index.kept_counts(t_bin=self.t_bin) > 0

    def _place_pair(self, td):
        tk = self.tensor_keys
        index = self._ready_index()
        rows = index.row_of(_flat(_req(td, tk.bin_episode)).long(), _flat(_req(td, tk.bin_step)).long())
        poses = _req(td, tk.place_pose)
        before = _crop(_req(td, tk.place_image), poses, self.window)
        result = _crop(_req(td, tk.result_image), poses, self.window)
        j = index.draw_kept(rows, t_bin=self.t_bin, generator=self.generator)
        target = _crop(index.gather(j, tk.result_image), poses, self.window)
        # the pair was tested on the stored images; a sample whose own images differ from the store's is tested again
        ok = (j >= 0) & placed_object_kept(before, result, target)
        j = torch.where(ok, j, torch.full_like(j, -1))
        target[~ok] = 0
        self._record_partner(td, j)
        return before, target, ok


class NegativeForesightSample(SampleTransform):
    """Negative foresight (negative, C = 0).

    Paper §III-C: "We create negative pairs using either identical images (for both s'_place
    and s'_{t+1; place}) or positive pairs in the wrong temporal order (s'_{t+1; place},
    s'_place)."

    Each sample draws one of three variants with probabilities ``variant_probs``: identical
    before windows ``(before, before)``, identical result windows ``(result, result)``, or the
    reversed pair ``(result, before)``; all at the executed place pose.

    Args:
        variant_probs: probabilities of (identical before, identical result, reversed).
        variant_key: if set, the drawn variant (0, 1, 2) is written there.

    Examples:
        >>> from torchrl_pp.data.samples import NegativeForesightSample
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 3  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
        >>> s = NegativeForesightSample(variant_probs=(1.0, 0.0, 0.0))(data.clone())
        >>> bool((s["place_window"] == s["target_window"]).all())
        True
    """

    sample_type = SampleType.NEGATIVE_FORESIGHT
    IDENTICAL_BEFORE, IDENTICAL_RESULT, REVERSED = 0, 1, 2

    def __init__(self, *, variant_probs: Sequence[float] = (0.25, 0.25, 0.5),
                 variant_key: NestedKey | None = None, **kwargs: Any):
        super().__init__(**kwargs)
        p = torch.tensor(variant_probs, dtype=torch.float)
        if p.numel() != 3 or bool((p < 0).any()) or float(p.sum()) <= 0:
            raise ValueError("variant_probs: three non-negative numbers")
        self.variant_probs = (p / p.sum()).tolist()
        self.variant_key = variant_key

    def _place_pair(self, td):
        before, after = self._hindsight_windows(td)
        B = td.shape[0]
        v = torch.multinomial(torch.tensor(self.variant_probs), B, replacement=True, generator=self.generator)
        m = lambda k: (v == k).view(B, 1, 1, 1)  # noqa: E731
        place = torch.where(m(self.IDENTICAL_RESULT) | m(self.REVERSED), after, before)
        target = torch.where(m(self.IDENTICAL_RESULT), after, before)
        if self.variant_key is not None:
            td.set(self.variant_key, v)
        return place, target, torch.ones(B, dtype=torch.bool)


class AugmentedHindsightSample(SampleTransform):
    """Augmented hindsight (negative, C = 0).

    Paper §III-C: "we generate additional negative samples by jiggling the pose of the place
    images s'. In particular, we jiggle real hindsight images with a minimum displacement of
    1 mm or 3 deg."

    The executed place pose is perturbed by ``(dx, dy, dtheta)`` in its own frame
    (:func:`sample_jiggle`: triangular magnitudes, random signs), and *both* hindsight windows
    are cut at the jiggled pose: the pair is a real before/after pair seen from a pose the
    object was not placed at, which is what the place reward must score low at inference
    (where before and goal windows are cut at the same candidate pose).

    The defaults are the authors' code's: each of ``dx, dy, dtheta`` triangular with minimum 1 mm /
    0.06 rad, mode 6 mm / 0.32 rad and maximum 5 cm / 1.5 rad, so every jiggle both moves and turns, by
    28 mm and 33 deg at the median. The paper asks only for "1 mm *or* 3 deg": ``turn_only`` and
    ``move_only`` give a share of jiggles that only turn or only move, and ``log_uniform`` draws
    log-uniform magnitudes between ``minimum`` and ``maximum`` (the move's length in a uniform
    direction), so that near misses are common: a place centred but turned by a few degrees, or turned
    right but a few millimetres off. Measured at the quickstart's scale (30 isolation placements per
    model, ``docs/experiments/2026-12-19-training-sample-defects.md``): a third of each kind, with either
    magnitude law, made the default system's placement 3-4 times worse than the authors' jiggles, which
    stay the default.

    Args:
        minimum, mode, maximum: jiggle magnitudes per component (m, m, rad).
        turn_only: share of jiggles whose translation is set to zero (their rotation stays at
            least ``minimum[2]``, which must then be at least 3 deg).
        move_only: share of jiggles whose rotation is set to zero (their translation stays at
            least ``minimum[0:2]``, which must then be at least 1 mm).
        log_uniform: draw log-uniform magnitudes between ``minimum`` and ``maximum`` (the move's
            length, in a uniform direction); ``False``: :func:`sample_jiggle`'s triangular
            per-component draws with ``mode``.
        jiggle_key: if set, the drawn ``(dx, dy, dtheta)`` is written there.

    Examples:
        >>> from torchrl_pp.data.samples import AugmentedHindsightSample
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 64  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
        >>> s = AugmentedHindsightSample(turn_only=1 / 3, move_only=1 / 3, log_uniform=True, jiggle_key="jiggle",
        ...                              seed=0)(data.clone())
        >>> moved = s["jiggle"][:, :2].norm(dim=1) >= 0.001 - 1e-7
        >>> turned = s["jiggle"][:, 2].abs() >= 0.06
        >>> bool((moved | turned).all()), bool((moved & ~turned).any()), bool((turned & ~moved).any())
        (True, True, True)
        >>> t = AugmentedHindsightSample(turn_only=1.0, move_only=0.0, log_uniform=False, jiggle_key="jiggle", seed=0)(
        ...     data[:4].clone())
        >>> t["jiggle"][:, :2].abs().max().item(), bool((t["jiggle"][:, 2].abs() >= 0.06).all())
        (0.0, True)
    """

    sample_type = SampleType.AUGMENTED_HINDSIGHT

    def _log_uniform_jiggle(self, n: int) -> torch.Tensor:
        """``(n, 3)``: a move of log-uniform length in any direction and a log-uniform turn of random sign."""
        g = self.generator
        u = torch.rand(n, 4, generator=g, dtype=torch.float64)
        r_lo, r_hi = max(self.minimum[:2]), max(self.maximum[:2])
        t_lo, t_hi = self.minimum[2], self.maximum[2]
        r = r_lo * (r_hi / r_lo) ** u[:, 0] if r_hi > 0 else torch.zeros(n, dtype=torch.float64)
        phi = 2 * math.pi * u[:, 1]
        turn = t_lo * (t_hi / t_lo) ** u[:, 2] if t_hi > 0 else torch.zeros(n, dtype=torch.float64)
        sign = torch.where(u[:, 3] < 0.5, -1.0, 1.0)
        return torch.stack([r * torch.cos(phi), r * torch.sin(phi), sign * turn], -1).float()

    def __init__(self, *, minimum: Sequence[float] = (0.001, 0.001, 0.06),
                 mode: Sequence[float] = (0.006, 0.006, 0.32),
                 maximum: Sequence[float] = (0.05, 0.05, 1.5),
                 turn_only: float = 0.0, move_only: float = 0.0, log_uniform: bool = False,
                 jiggle_key: NestedKey | None = None, **kwargs: Any):
        super().__init__(**kwargs)
        self.log_uniform = bool(log_uniform)
        self.minimum, self.mode, self.maximum = tuple(minimum), tuple(mode), tuple(maximum)
        sample_jiggle(1, minimum=minimum, mode=mode, maximum=maximum)  # validates the ranges
        if not (self.minimum[0] >= 0.001 or self.minimum[1] >= 0.001 or self.minimum[2] >= math.radians(3)):
            # the paper's definition; a smaller minimum would allow near-real pairs as negatives
            raise ValueError("minimum must keep jiggles at least 1 mm or 3 deg")
        check_share("turn_only", turn_only)
        check_share("move_only", move_only)
        if turn_only + move_only > 1 + 1e-9:
            raise ValueError(f"turn_only + move_only must be at most 1, got {turn_only} + {move_only}")
        if turn_only > 0 and self.minimum[2] < math.radians(3):
            raise ValueError(f"turn-only jiggles need a rotation minimum of at least 3 deg, got {self.minimum[2]} rad")
        if move_only > 0 and max(self.minimum[:2]) < 0.001:
            raise ValueError(f"move-only jiggles need a translation minimum of at least 1 mm, got {self.minimum[:2]} m")
        self.turn_only = float(turn_only)
        self.move_only = float(move_only)
        self.jiggle_key = jiggle_key

    def _place_pair(self, td):
        B = td.shape[0]
        if self.log_uniform:
            jig = self._log_uniform_jiggle(B)
        else:
            jig = sample_jiggle(B, minimum=self.minimum, mode=self.mode, maximum=self.maximum,
                                generator=self.generator)
        if self.turn_only > 0 or self.move_only > 0:  # no draw otherwise: such runs keep their random stream
            u = torch.rand(B, generator=self.generator)
            jig[u < self.turn_only, :2] = 0.0
            jig[(u >= self.turn_only) & (u < self.turn_only + self.move_only), 2] = 0.0
        poses = jiggle_poses(_req(td, self.tensor_keys.place_pose), jig)
        before, after = self._hindsight_windows(td, poses)
        if self.jiggle_key is not None:
            td.set(self.jiggle_key, jig)
        return before, after, torch.ones(B, dtype=torch.bool)


class TurnJiggleSample(AugmentedHindsightSample):
    """Turn jiggle (negative, C = 0): our addition, for the Merge NN only.

    The real hindsight pair cut at the executed place pose turned by ``dtheta`` (the rotation
    part of :func:`sample_jiggle`: at least 0.06 rad = 3.4 deg), not moved, with the executed
    grasp window: held as the grasp window shows, the object would have come down turned.

    Why the Merge NN only: the Place NN's ``xi_p`` does not see the grasp, and an object held
    turned by ``dtheta`` in the hand gives this very pair at the turned pose, so for ``xi_p`` it is
    no negative. :class:`AugmentedHindsightSample` with ``turn_only`` trains both nets on such
    pairs; measured (``docs/experiments/2026-12-16-turn-negatives-and-full-turn.md``), it sharpened the Merge NN's ranking of turns
    and made placement worse, most of all for the objects held in many ways (L-block,
    semicircle). Here :class:`~torchrl_pp.objectives.loss.PickPlaceLoss` gives the Place NN weight 0 and
    the Grasp NN does not train on it. Measured too: placement got worse as much
    (the Merge NN then ranks moves worse), so it is off in every recipe, kept for experiments.

    Args:
        as :class:`AugmentedHindsightSample` (its ``turn_only`` is 1).

    Examples:
        >>> from torchrl_pp.data.samples import TurnJiggleSample
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 4  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
        >>> s = TurnJiggleSample(jiggle_key="jiggle", seed=0)(data.clone())
        >>> s["jiggle"][:, :2].abs().max().item(), s["contrastive_label"].unique().tolist()
        (0.0, [0.0])
    """

    sample_type = SampleType.TURN_JIGGLE

    def __init__(self, *, turn_only: float = 1.0, move_only: float = 0.0, **kwargs: Any):
        if turn_only != 1.0 or move_only != 0.0:
            raise ValueError(f"a turn jiggle only turns (turn_only 1, move_only 0), got {turn_only!r}, {move_only!r}")
        super().__init__(turn_only=1.0, move_only=0.0, **kwargs)


class GoalSample(SampleTransform):
    """Goal (negative, C = 0), with confident learning.

    Paper §III-C: "The goal image pair (s'_place, s'_goal) is used as a negative sample. [...]
    If a trained classifier predicts a goal image sample to be from the real data
    distribution with given certainty, we remove the goal image from the noise distribution
    furthermore." Here: goal samples whose predicted contrastive loss is above 0.7
    after 100 epochs are removed.

    The pair is the place-before and the demonstrated goal window, at the executed place pose.
    A goal sample is identified by its transition's ``(bin_episode, bin_step)``; the trainer
    calls :meth:`update_confident` with the model's place reward on goal samples, and those
    judged real leave the noise distribution (:meth:`eligible` drops them; a standalone
    forward marks them invalid). The exclusion set is part of ``state_dict`` (extra state), so
    it checkpoints with the mixer or any module holding this transform.

    Args:
        loss_threshold: a goal sample is removed when its contrastive loss as a negative,
            ``-log(1 - xi)``, exceeds this (0.7, i.e. ``xi > 1 - exp(-0.7) = 0.503``).
        start_epoch: no removal before this epoch.

    Examples:
        >>> import torch
        >>> from torchrl_pp.data.samples import GoalSample
        >>> g = GoalSample(start_epoch=1)
        >>> g.update_confident(bin_episode=torch.tensor([3, 4]), bin_step=torch.tensor([0, 0]),
        ...                    probability=torch.tensor([0.9, 0.1]), epoch=1)
        1
        >>> g.is_excluded(torch.tensor([3, 4]), torch.tensor([0, 0])).tolist()
        [True, False]
    """

    sample_type = SampleType.GOAL

    def __init__(self, *, loss_threshold: float = 0.7, start_epoch: int = 100, **kwargs: Any):
        super().__init__(**kwargs)
        self.loss_threshold = float(loss_threshold)
        self.start_epoch = int(start_epoch)
        self._excluded = torch.zeros(0, dtype=torch.long)  # sorted transition_key(episode, step)

    @staticmethod
    def _ids(bin_episode, bin_step) -> torch.Tensor:
        return transition_key(_flat(torch.as_tensor(bin_episode)), _flat(torch.as_tensor(bin_step)))

    @property
    def num_excluded(self) -> int:
        return int(self._excluded.numel())

    def is_excluded(self, bin_episode: torch.Tensor, bin_step: torch.Tensor) -> torch.Tensor:
        ids = self._ids(bin_episode, bin_step)
        if self._excluded.numel() == 0:
            return torch.zeros(ids.shape, dtype=torch.bool)
        pos = torch.searchsorted(self._excluded, ids).clamp_max(self._excluded.numel() - 1)
        return self._excluded[pos] == ids

    def update_confident(self, *, bin_episode: torch.Tensor, bin_step: torch.Tensor, probability: torch.Tensor,
                         epoch: int | None = None) -> int:
        """Confident-learning hook: remove goal samples the classifier already judges real.

        Args:
            bin_episode, bin_step: identify the goal samples (``(B,)``); the mixer's batches
                carry them at the root.
            probability: the model's place reward ``xi`` for these goal pairs (``(B,)`` or
                ``(B, 1)``, in ``[0, 1]``; pass ``sigmoid`` of the raw merge logit).
            epoch: the trainer's epoch; nothing happens before ``start_epoch`` (``None``: the
                caller decided it is time, no check).

        Returns:
            the number of newly removed goal samples.
        """
        if epoch is not None and epoch < self.start_epoch:
            return 0
        p = _flat(torch.as_tensor(probability).detach().float()).clamp(0, 1 - 1e-7)
        loss = -torch.log1p(-p)
        ids = self._ids(bin_episode, bin_step)[loss > self.loss_threshold]
        before = self._excluded.numel()
        self._excluded = torch.unique(torch.cat([self._excluded, ids]))  # unique sorts
        return int(self._excluded.numel() - before)

    def get_extra_state(self) -> dict:
        return {"excluded": self._excluded.clone(), "key": "transition_key"}

    def set_extra_state(self, state: dict) -> None:
        ids = torch.as_tensor(state["excluded"]).long()
        if state.get("key") != "transition_key":  # a checkpoint keyed episode * 2**32 + step
            ids = transition_key(ids >> 32, ids & 0xFFFFFFFF)
        self._excluded = ids.sort().values

    def eligible(self, index: TransitionIndex) -> torch.Tensor:
        # a goal that shows nothing to place is no goal (an empty bin is a trivial negative)
        return index.success & index.goal_shown & ~self.is_excluded(index.episode, index.step)

    def _place_pair(self, td):
        tk = self.tensor_keys
        poses = _req(td, tk.place_pose)
        before = _crop(_req(td, tk.place_image), poses, self.window)
        goal = _crop(_req(td, tk.goal_image), poses, self.window)
        valid = ~self.is_excluded(_req(td, tk.bin_episode), _req(td, tk.bin_step))
        valid &= geometry.shows_object(_req(td, tk.goal_image))  # an empty bin is nothing to place
        return before, goal, valid


class OtherHindsightSample(PartneredSample):
    """Other hindsight (negative, C = 0).

    Paper §III-C: "place images of independent actions a_g and a_p are used. In particular,
    this results in mismatching object types as negative samples."

    The target is the hindsight result window of an independent transition ``j`` (a
    successful grasp of *another* bin episode, cut at ``j``'s own place pose), paired with
    ``i``'s grasp and place-before windows. The object in the target was placed by another
    grasp, so the sample is about the grasp/place match: in the authors' code it trains only
    the Merge NN (:class:`~torchrl_pp.objectives.loss.PickPlaceLoss` gives it place weight 0 by default).

    Args:
        source: the stored transitions or a shared :class:`TransitionIndex`.
        auto_refresh: as in :class:`PartneredSample`.

    Examples:
        >>> from torchrl_pp.data.samples import OtherHindsightSample
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 6  # transitions, bin episodes of 2 actions: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n) // 2, "bin_step": torch.arange(n) % 2}}, [n])
        >>> s = OtherHindsightSample(source=data, seed=0)(data.clone())
        >>> bool(s["place_valid"].all())
        True
    """

    sample_type = SampleType.OTHER_HINDSIGHT

    def eligible(self, index: TransitionIndex) -> torch.Tensor:
        return _has_independent_partner(index)

    def _place_pair(self, td):
        tk = self.tensor_keys
        index = self._ready_index()
        j = index.draw_independent(_flat(_req(td, tk.bin_episode)).long(), generator=self.generator)
        other = index.gather(j, tk.result_image)
        other_pose = index.gather(j, tk.place_pose)
        before = _crop(_req(td, tk.place_image), _req(td, tk.place_pose), self.window)
        target = _crop(other, other_pose, self.window)
        self._record_partner(td, j)
        return before, target, j >= 0


def _has_independent_partner(index: TransitionIndex) -> torch.Tensor:
    """Successful transitions for which a successful one of *another* bin episode exists."""
    ok = index.success.clone()
    if index.success.any():
        eps = index.episode[index.success].unique()
        if eps.numel() == 1:
            ok &= index.episode != eps[0]
    return ok


class OtherGraspSample(PartneredSample):
    """Other grasp (negative, C = 0): the real place pair with an independent action's grasp.

    Paper §III-C, "other hindsight", read the other way round: "place images of independent
    actions a_g and a_p are used. In particular, this results in mismatching object types as
    negative samples." :class:`OtherHindsightSample` follows the authors' code and swaps the
    *place* side (another episode's result as target), which the Merge NN can reject from
    the place windows alone. Here the place pair is ``i``'s own hindsight pair and the *grasp*
    window is that of an independent transition ``j`` (a successful grasp of another bin
    episode, cut at ``j``'s grasp pose): the object in the hand is, most often, not the one
    that made this result. Only the Merge NN can see the mismatch, which is what it must
    judge in clutter: whether the grasped object is the one the goal shows.

    ``j`` may hold an object of the same type (a false negative, about 1 in 9 with the nine
    primitives); no object identity is read, so recorded real-robot data works the same. As
    for the other grasp/place-match types, the Place NN (``xi_p`` ignores the grasp, so the
    pair is a positive for it) and the Grasp NN do not train on these samples.

    Args:
        source: the stored transitions or a shared :class:`TransitionIndex`.
        auto_refresh: as in :class:`PartneredSample`.

    Examples:
        >>> from torchrl_pp.data.samples import OtherGraspSample
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 6  # transitions, bin episodes of 2 actions: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n) // 2, "bin_step": torch.arange(n) % 2}}, [n])
        >>> s = OtherGraspSample(source=data, seed=0)(data.clone())
        >>> s["contrastive_label"].unique().tolist(), bool(s["place_valid"].all())
        ([0.0], True)
    """

    sample_type = SampleType.OTHER_GRASP

    def eligible(self, index: TransitionIndex) -> torch.Tensor:
        return _has_independent_partner(index)

    def _write_samples(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = super()._write_samples(tensordict)
        tk = self.tensor_keys
        index = self._ready_index()
        j = index.draw_independent(_flat(_req(td, tk.bin_episode)).long(), generator=self.generator)
        window = _crop(index.gather(j, tk.grasp_image), index.gather(j, tk.grasp_pose), self.window)
        td.set(tk.grasp_window, window)
        td.set(tk.place_valid, _req(td, tk.place_valid) & (j >= 0).unsqueeze(-1))
        self._record_partner(td, j)
        return td

    def _place_pair(self, td):
        before, after = self._hindsight_windows(td)
        return before, after, torch.ones(td.shape[0], dtype=torch.bool)


class GraspJiggleSample(SampleTransform):
    """Grasp jiggle (negative, C = 0): our addition to the paper's types, for the Merge NN.

    The place pair is the real hindsight pair, but the grasp window is cut at a grasp pose
    moved along the jaws (the gripper's y axis) or turned by a half turn (the same physical
    grasp with its frame flipped). Held that way, the object would sit elsewhere in the
    hand, so this grasp followed by this place would not give this result.

    Why: the Place NN's ``xi_p`` sees no grasp, so only the Merge NN can tell *where along an
    object* it was held, which decides where the TCP must go. The paper's place-side jiggle
    (:class:`AugmentedHindsightSample`) moves the place and result windows together. The Merge
    NN can then score a place by how the result window alone looks, and never learn to read
    the grasp. Measured on the ``paper`` model: its Merge NN ranked places without regard to
    where the grasp held the object. Jiggling the grasp side teaches exactly that.

    Not along the closing axis (x): a parallel gripper centres the object between its jaws,
    so a grasp moved along x would hold it the same way (a false negative). The Place NN
    gets weight 0 on these samples (:class:`~torchrl_pp.objectives.loss.PickPlaceLoss`): for ``xi_p``,
    which ignores the grasp, the pair is a positive. The Grasp NN does not train on the moved
    window either.

    Args:
        minimum, mode, maximum: magnitude of the shift along the jaws (m), triangular.
        flip: share of samples turned by a half turn instead (any shift up to ``maximum``).
        jiggle_key: if set, the drawn ``(dx, dy, dtheta)`` is written there (``dx`` always 0).

    Examples:
        >>> from torchrl_pp.data.samples import GraspJiggleSample
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 6  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
        >>> s = GraspJiggleSample(jiggle_key="jiggle", seed=0)(data.clone())
        >>> s["contrastive_label"].unique().tolist(), s["grasp_window"].shape
        ([0.0], torch.Size([6, 1, 32, 32]))
    """

    sample_type = SampleType.GRASP_JIGGLE

    def __init__(self, *, minimum: float = 0.002, mode: float = 0.008, maximum: float = 0.03, flip: float = 0.3,
                 jiggle_key: NestedKey | None = None, **kwargs: Any):
        super().__init__(**kwargs)
        if not 0.001 <= minimum <= mode <= maximum:
            raise ValueError(f"need 1 mm <= minimum <= mode <= maximum, got {minimum}, {mode}, {maximum}")
        check_share("flip", flip)
        self.minimum, self.mode, self.maximum, self.flip = float(minimum), float(mode), float(maximum), float(flip)
        self.jiggle_key = jiggle_key

    def _write_samples(self, tensordict: TensorDictBase) -> TensorDictBase:
        td = super()._write_samples(tensordict)
        tk = self.tensor_keys
        B = td.shape[0]
        shift = sample_jiggle(B, minimum=(0.0, self.minimum, 0.0), mode=(0.0, self.mode, 0.0),
                              maximum=(0.0, self.maximum, 0.0), generator=self.generator)
        flipped = torch.rand(B, generator=self.generator) < self.flip
        free = (torch.rand(B, generator=self.generator) * 2 - 1) * self.maximum  # a flip needs no shift
        jig = torch.zeros(B, 3, dtype=shift.dtype)
        jig[:, 1] = torch.where(flipped, free.to(shift.dtype), shift[:, 1])
        jig[:, 2] = torch.where(flipped, math.pi, 0.0)
        poses = jiggle_poses(_req(td, tk.grasp_pose), jig)
        td.set(tk.grasp_window, _crop(_req(td, tk.grasp_image), poses, self.window))
        if self.jiggle_key is not None:
            td.set(self.jiggle_key, jig)
        return td

    def _place_pair(self, td):
        before, after = self._hindsight_windows(td)
        return before, after, torch.ones(td.shape[0], dtype=torch.bool)


class GraspOnlySample(SampleTransform):
    """Grasp only: a grasp sample for the Grasp NN, without a place pair.

    The paper's Grasp NN trains on all grasps, successful or not; this type also lets
    grasp-only data (no place) train it. The place windows are zeros and
    :data:`PLACE_VALID` is False, so the place terms ignore it.

    Examples:
        >>> from torchrl_pp.data.samples import GraspOnlySample
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 2  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
        >>> s = GraspOnlySample()(data.clone())
        >>> s["place_valid"].flatten().tolist()
        [False, False]
    """

    sample_type = SampleType.GRASP_ONLY

    def _place_pair(self, td):
        B, C = td.shape[0], _req(td, self.tensor_keys.grasp_image).shape[1]
        z = torch.zeros(B, C, self.window, self.window)
        return z, z.clone(), torch.zeros(B, dtype=torch.bool)

    def eligible(self, index: TransitionIndex) -> torch.Tensor:
        return torch.ones_like(index.success)


#: SampleType -> transform class.
SAMPLE_TRANSFORMS = {
    SampleType.HINDSIGHT: HindsightSample,
    SampleType.FURTHER_HINDSIGHT: FurtherHindsightSample,
    SampleType.NEGATIVE_FORESIGHT: NegativeForesightSample,
    SampleType.AUGMENTED_HINDSIGHT: AugmentedHindsightSample,
    SampleType.GOAL: GoalSample,
    SampleType.OTHER_HINDSIGHT: OtherHindsightSample,
    SampleType.GRASP_ONLY: GraspOnlySample,
    SampleType.GRASP_JIGGLE: GraspJiggleSample,
    SampleType.OTHER_GRASP: OtherGraspSample,
    SampleType.TURN_JIGGLE: TurnJiggleSample,
}
