"""The transition store and the training-batch sampler that mixes the paper's sample types.

Transitions (one per env step, keys of :mod:`torchrl_pp.keys`) are stored once, raw, in a
TorchRL :class:`~torchrl.data.TensorDictReplayBuffer` on a
:class:`~torchrl.data.LazyMemmapStorage` in a folder: the images are memory-mapped files
there, so the data outlives the process, and :func:`save_transition_buffer` (TorchRL's
``dumps``) writes the small metadata (length, write cursor) that lets
:func:`make_transition_buffer` resume from the same folder.

Training batches are made by :class:`TrainingSampler`: for each sample type of a configurable
mix it draws source transitions among those eligible for the type (e.g. successful grasps
with a later step in their bin episode for further hindsight), runs the type's transform
from :mod:`torchrl_pp.data.samples` on them and concatenates the results. The mixer is its own
sampling wrapper rather than a transform inside the buffer because it changes the batch
composition (TorchRL's ``TensorDictReplayBuffer`` writes ``"index"`` after the transforms
and needs the batch size unchanged).

How ``p(i)`` of eq. 1 is obtained: the NCE correction ``y = z - log p(i)`` uses the
probability of a sample of ``i``'s type among the samples the NCE terms see, the place-valid
ones (:func:`~torchrl_pp.data.samples.type_log_p`): grasp-only samples and failed grasps are part
of the batch but of no NCE term. The batch's composition follows the configured mix weights
``w``, renormalised over the types that have eligible sources at that moment (early in a run,
before any bin episode has a second step, further hindsight has none); counts per type are
fixed by largest-remainder rounding, so every batch has the same composition.

Examples:
    >>> import tempfile
    >>> from torchrl_pp.data.buffer import make_transition_buffer, save_transition_buffer, TrainingSampler
    >>> folder = tempfile.mkdtemp()
    >>> rb = make_transition_buffer(folder, max_size=100)
    >>> import torch
    >>> from tensordict import TensorDict
    >>> n = 12  # transitions, bin episodes of 3 actions: each grasps a box and puts it at the place pose (the centre)
    >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
    >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
    >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
    ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
    ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
    ...              "bin_episode": torch.arange(n) // 3, "bin_step": torch.arange(n) % 3}}, [n])
    >>> _ = rb.extend(data)
    >>> save_transition_buffer(rb, folder)
    >>> len(make_transition_buffer(folder, max_size=100))  # resumed from the folder
    12
    >>> mixer = TrainingSampler(rb, seed=0)
    >>> batch = mixer.sample(16)
    >>> batch["place_window"].shape
    torch.Size([16, 1, 32, 32])
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer

from torchrl_pp import keys as K
from torchrl_pp.keys import SampleType
from torchrl_pp.data.samples import (
    PLACE_VALID,
    SAMPLE_TRANSFORMS,
    TRAINING_KEYS,
    GoalSample,
    SampleTransform,
    TransitionIndex,
    make_generator,
    type_log_p,
    check_share,
)

if TYPE_CHECKING:
    from collections.abc import Iterable

    from tensordict.nn import TensorDictModuleBase
    from tensordict.utils import NestedKey
    from torchrl.data import ReplayBuffer, Storage

    from torchrl_pp.nets.networks import PickPlaceNets

__all__ = ["DEFAULT_MIX", "TransitionStore", "make_transition_buffer", "save_transition_buffer", "TrainingSampler",
           "successful_rows"]

#: Default mix weights (normalised by the mixer). The paper gives no proportions; this
#: keeps ~40 % positives (the loss's per-sample weights 1 + 3 * label then balance the
#: classes) and spends most negatives on the precise ones (jiggles), which set the accuracy.
DEFAULT_MIX: dict[SampleType, float] = {
    SampleType.HINDSIGHT: 0.3,
    SampleType.FURTHER_HINDSIGHT: 0.1,
    SampleType.NEGATIVE_FORESIGHT: 0.1,
    SampleType.AUGMENTED_HINDSIGHT: 0.3,
    SampleType.GOAL: 0.1,
    SampleType.OTHER_HINDSIGHT: 0.1,
    SampleType.GRASP_ONLY: 0.0,
    SampleType.GRASP_JIGGLE: 0.0,
    SampleType.OTHER_GRASP: 0.0,
    SampleType.TURN_JIGGLE: 0.0,
}

_METADATA = "buffer_metadata.json"


def make_transition_buffer(
    path: str | Path,
    *,
    max_size: int = 100_000,
    resume: bool = True,
    batch_size: int | None = None,
    **kwargs: Any,
) -> TensorDictReplayBuffer:
    """The transition store: a ``TensorDictReplayBuffer`` on ``LazyMemmapStorage`` in ``path``.

    Args:
        path: folder of the store (images under ``path/storage``). Created if missing.
        max_size: capacity in transitions (older ones are overwritten round-robin).
        resume: load the length and cursor saved by :func:`save_transition_buffer` when the
            folder has them; ``False`` starts empty (existing files are overwritten).
        batch_size: default batch of ``rb.sample()`` (the mixer passes its own).
        **kwargs: passed to ``TensorDictReplayBuffer`` (e.g. ``sampler``, ``transform``).

    Returns:
        the replay buffer; ``extend`` it with transitions, ``save_transition_buffer`` it to
        make the additions resumable.

    Examples:
        >>> import tempfile
        >>> rb = make_transition_buffer(tempfile.mkdtemp(), max_size=10)
        >>> len(rb)
        0
    """
    path = Path(path).absolute()
    path.mkdir(parents=True, exist_ok=True)
    storage = LazyMemmapStorage(max_size, scratch_dir=path / "storage", existsok=True, auto_cleanup=False)
    rb = TensorDictReplayBuffer(storage=storage, batch_size=batch_size, **kwargs)
    if resume and (path / _METADATA).exists():
        rb.loads(path)
    return rb


def successful_rows(spec: str, *, limit: int, seed: int = 0) -> tuple[TransitionIndex, torch.Tensor]:
    """A stored buffer's index and up to ``limit`` random rows with a successful grasp (diagnostics).

    Args:
        spec: ``PATH[:LO:HI]``: a buffer folder and optionally a range of storage indices
            (e.g. the isolation part of a curriculum run).
        limit: rows drawn at most.
        seed: the draw.

    Returns:
        the :class:`~torchrl_pp.data.samples.TransitionIndex` and the rows; ``index.data()[rows]``
        reads their transitions (images included, so read many in chunks). A range without a
        successful grasp ends the (diagnostic) program with a one-line message.

    Examples:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 16  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
        >>> TransitionStore(d, capacity=16).extend(data)
        >>> index, rows = successful_rows(f"{d}:0:8", limit=4)
        >>> bool((rows < 8).all()) and rows.numel() <= 4
        True
    """
    path, lo, hi = (str(spec).split(":") + ["", ""])[:3]
    index = TransitionIndex(make_transition_buffer(path, resume=True)).refresh()
    lo, hi = int(lo or 0), min(len(index), int(hi or len(index)))
    rows = torch.nonzero(index.success[lo:hi]).flatten() + lo
    if rows.numel() == 0:
        raise SystemExit(f"{spec}: no successful grasps in that range; check the path and LO:HI")
    return index, rows[torch.randperm(rows.numel(), generator=torch.Generator().manual_seed(seed))[:limit]]


def save_transition_buffer(rb: TensorDictReplayBuffer, path: str | Path) -> None:
    """Write the buffer's metadata (and sampler/writer state) so it resumes from ``path``.

    The transitions themselves are already on disk (memory-mapped); this is cheap, call it
    after each collection round or with every checkpoint.
    """
    rb.dumps(Path(path).absolute())


class TransitionStore:
    """The run's transition store: :func:`make_transition_buffer` plus flushing on every extend.

    Args:
        path: folder of the store (created if missing).
        capacity: transitions held (round-robin overwrite beyond).
        resume: reopen what a previous process stored in ``path``.
        autoflush: write the metadata after each :meth:`extend` (cheap: the memmaps are
            already in place), so a crash loses nothing that ``extend`` returned.

    Examples:
        >>> import tempfile
        >>> from torchrl_pp.data.buffer import TransitionStore
        >>> folder = tempfile.mkdtemp()
        >>> store = TransitionStore(folder, capacity=50)
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 5  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
        >>> store.extend(data)
        >>> len(TransitionStore(folder, capacity=50))
        5
    """

    def __init__(self, path: str | Path, *, capacity: int = 100_000, resume: bool = True, autoflush: bool = True):
        self.path = Path(path).absolute()
        self.capacity = int(capacity)
        self.autoflush = autoflush
        self.buffer = make_transition_buffer(self.path, max_size=self.capacity, resume=resume)
        self.version = 0  # bumped on every extend

    @property
    def storage(self) -> Storage:
        return self.buffer.storage

    def extend(self, transitions: TensorDictBase) -> None:
        """Append transitions (batch dim = transitions; extra batch dims are flattened)."""
        transitions = transitions.reshape(-1)
        # the replay buffer writes "index" into what it stores: keep the caller's td clean
        self.buffer.extend(transitions.exclude("index").clone(False))
        self.version += 1
        if self.autoflush:
            self.flush()

    def flush(self) -> None:
        """Make the current content resumable (:func:`save_transition_buffer`)."""
        if len(self.buffer):
            save_transition_buffer(self.buffer, self.path)

    def bytes_to_hold(self, transitions: int) -> int:
        """Disk bytes the memory maps still need to hold ``transitions`` in all.

        The maps are made at full capacity but sparse: their blocks are written as transitions
        arrive, so a run's disk use grows with its actions. 0 before the first :meth:`extend`
        (the transition's size is not known yet).

        Examples:
            >>> import tempfile
            >>> store = TransitionStore(tempfile.mkdtemp(), capacity=50)
            >>> store.bytes_to_hold(10)
            0
            >>> import torch
            >>> from tensordict import TensorDict
            >>> n = 5  # transitions, one action per bin episode: each grasps a box and puts it at the place pose (the centre)
            >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
            >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
            >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
            ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
            ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
            ...              "bin_episode": torch.arange(n), "bin_step": torch.zeros(n, dtype=torch.long)}}, [n])
            >>> store.extend(data)
            >>> store.bytes_to_hold(10) == 5 * store.bytes_to_hold(6)
            True
        """
        maps = list((self.path / "storage").rglob("*.memmap"))
        if not len(self.buffer) or not maps:
            return 0
        per_transition = sum(f.stat().st_size for f in maps) / self.capacity
        return int(per_transition * max(0, min(transitions, self.capacity) - len(self.buffer)))

    def __len__(self) -> int:
        return len(self.buffer)

    def __getitem__(self, index):
        return self.buffer.storage[index]


def as_sample_type(t) -> SampleType:
    """A :class:`~torchrl_pp.keys.SampleType` from itself, its value or its name (``"hindsight"``)."""
    if isinstance(t, str):
        try:
            return SampleType[t.upper()]
        except KeyError:
            raise ValueError(f"unknown sample type {t!r}; known: {[x.name.lower() for x in SampleType]}") from None
    return SampleType(t)


def _positive_weights(mix: Mapping) -> dict[SampleType, float]:
    """``{SampleType: weight}`` of the types with a positive weight; a ValueError for a non-number or none."""
    bad = [f"{t}: {w!r}" for t, w in dict(mix).items() if isinstance(w, bool) or not isinstance(w, (int, float))]
    if bad:
        raise ValueError(f"mix weights must be numbers, got {', '.join(bad)}")
    weights = {as_sample_type(t): float(w) for t, w in dict(mix).items() if float(w) > 0}
    if not weights:
        raise ValueError("the mix needs at least one type with a positive weight")
    return weights


def largest_remainder(weights: torch.Tensor, total: int) -> torch.Tensor:
    """Integer counts summing to ``total``, proportional to ``weights`` (Hamilton's method)."""
    exact = weights / weights.sum() * total
    counts = exact.floor().long()
    rest = total - int(counts.sum())
    if rest > 0:
        order = torch.argsort(exact - counts, descending=True, stable=True)
        counts[order[:rest]] += 1
    return counts


class TrainingSampler(torch.nn.Module):
    """Draws training batches with a configurable mix of the paper's sample types.

    Each sample carries :data:`~torchrl_pp.keys.SAMPLE_TYPE` and
    :data:`~torchrl_pp.keys.LOG_P` ``= log p(i)``, ``p(i)`` being the share of its type among the
    batch's place-valid samples (see the module docstring), plus ``"index"`` (the storage index of its source
    transition) and, at the root, ``bin_episode`` / ``bin_step`` of the source (the goal
    type's confident-learning hook takes those).

    Args:
        source: the transition store (a replay buffer from :func:`make_transition_buffer`,
            a TorchRL storage or a TensorDict of transitions).
        mix: ``{SampleType or its name ("hindsight", ...): weight}``; missing types get 0.
            Defaults to :data:`DEFAULT_MIX`.
        transforms: ``{SampleType: SampleTransform}`` to override the default transform of a
            type (e.g. ``FurtherHindsightSample(t_bin=3)``).
        transform_options: ``{SampleType or name: kwargs}`` for the default transform of a type,
            which keeps its seed (e.g. ``{"augmented_hindsight": {"mode": (0.002, 0.002, 0.1)}}``).
        batch_size: default batch size of :meth:`sample`.
        shuffle: shuffle the concatenated batch (types come out grouped otherwise).
        seed: seeds the index draws and every default transform.

    Examples:
        >>> from torchrl_pp.data.buffer import TrainingSampler
        >>> from torchrl_pp.keys import SampleType
        >>> import torch
        >>> from tensordict import TensorDict
        >>> n = 8  # transitions, bin episodes of 2 actions: each grasps a box and puts it at the place pose (the centre)
        >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
        >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
        >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
        ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
        ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
        ...              "bin_episode": torch.arange(n) // 2, "bin_step": torch.arange(n) % 2}}, [n])
        >>> m = TrainingSampler(data, mix={SampleType.HINDSIGHT: 1, SampleType.AUGMENTED_HINDSIGHT: 3}, seed=0)
        >>> b = m.sample(8)
        >>> sorted(b["sample_type"].tolist())
        [0, 0, 3, 3, 3, 3, 3, 3]
        >>> round(float(b["log_p"][b["sample_type"] == 0][0]), 4) == round(math.log(0.25), 4)
        True
    """

    def __init__(
        self,
        source: TransitionIndex | ReplayBuffer | Storage | TensorDictBase,
        *,
        mix: Mapping[SampleType, float] | None = None,
        transforms: Mapping[SampleType, SampleTransform] | None = None,
        transform_options: Mapping[SampleType, dict] | None = None,
        batch_size: int = 64,
        shuffle: bool = True,
        seed: int | None = None,
    ):
        super().__init__()
        self.index = source if isinstance(source, TransitionIndex) else TransitionIndex(source)
        self.mix = _positive_weights(DEFAULT_MIX if mix is None else mix)
        self.batch_size = int(batch_size)
        self.shuffle = shuffle
        self.generator = make_generator(seed)
        self._seed = seed
        self._options = {as_sample_type(t): dict(kw) for t, kw in (transform_options or {}).items()}
        self.sample_transforms = torch.nn.ModuleDict()
        given = dict(transforms or {})
        for t in self.mix:
            self._add_transform(t, given.get(t))
        self.last_counts: dict[SampleType, int] = {}

    def _add_transform(self, t: SampleType, tr: SampleTransform | None = None) -> None:
        """Register the transform of type ``t``: the given one, or the default one seeded by its
        position (the ``k``-th type gets ``seed + k``), so a type added later does not reseed the others."""
        if tr is None:
            seed = None if self._seed is None else self._seed + 1 + len(self.sample_transforms)
            tr = SAMPLE_TRANSFORMS[t](seed=seed, **self._options.get(t, {}))
        if hasattr(tr, "set_source"):
            tr.set_source(self.index)
            tr.auto_refresh = False  # refreshed once per batch here
        self.sample_transforms[t.name] = tr

    def set_half_turn(self, share: float) -> None:
        """Turn a ``share`` of every type's samples by a half turn from now on (``SampleTransform(half_turn=)``),
        types added later included; e.g. for an offline phase alone."""
        share = check_share("half_turn", share)
        for t in SampleType:
            self._options.setdefault(t, {})["half_turn"] = share
        for tr in self.sample_transforms.values():
            tr.half_turn = share

    def reseed(self, seed: int) -> None:
        """Restart every random stream from ``seed``: the index draws, and the ``k``-th type's
        transform at ``seed + 1 + k`` as at construction (e.g. a second draw of an offline phase).

        Examples:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> n = 8  # transitions, bin episodes of 2 actions: each grasps a box and puts it at the place pose (the centre)
            >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
            >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
            >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
            ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
            ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
            ...              "bin_episode": torch.arange(n) // 2, "bin_step": torch.arange(n) % 2}}, [n])
            >>> a = TrainingSampler(data, mix={"hindsight": 1, "augmented_hindsight": 1}, seed=0)
            >>> b = TrainingSampler(data, mix={"hindsight": 1, "augmented_hindsight": 1}, seed=5)
            >>> b.reseed(0)
            >>> bool((a.sample(4)["target_window"] == b.sample(4)["target_window"]).all())
            True
        """
        self._seed = int(seed)
        self.generator = make_generator(self._seed)
        for k, tr in enumerate(self.sample_transforms.values()):
            tr.generator = make_generator(self._seed + 1 + k)

    def set_mix(self, mix: Mapping[SampleType, float]) -> None:
        """Reweight the types drawn from now on (e.g. for an offline phase).

        The types this sampler already has keep their transforms, random streams and
        confident-learning state; a type it does not have yet gets its default transform (with
        the construction's ``transform_options``), seeded after the others; a type left out gets 0.

        Examples:
            >>> from torchrl_pp.data.buffer import TrainingSampler
            >>> import torch
            >>> from tensordict import TensorDict
            >>> n = 8  # transitions, bin episodes of 2 actions: each grasps a box and puts it at the place pose (the centre)
            >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
            >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
            >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
            ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
            ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
            ...              "bin_episode": torch.arange(n) // 2, "bin_step": torch.arange(n) % 2}}, [n])
            >>> m = TrainingSampler(data,
            ...                     mix={"hindsight": 1, "other_grasp": 1}, seed=0)
            >>> m.set_mix({"other_grasp": 3, "hindsight": 1})
            >>> sorted(m.sample(8)["sample_type"].tolist()).count(int(SampleType.OTHER_GRASP))
            6
        """
        negative = [f"{t}: {w!r}" for t, w in dict(mix).items() if isinstance(w, (int, float)) and w < 0]
        if negative:
            raise ValueError(f"mix weights must be numbers >= 0, got {', '.join(negative)}")
        weights = _positive_weights(mix)
        self.add_types(weights)
        self.mix = {t: weights[t] for t in self.sample_types if t in weights}

    def add_types(self, types: Iterable[SampleType | str]) -> None:
        """Give the sampler transforms for ``types`` (names or :class:`SampleType`) it lacks, at weight 0.

        :meth:`set_mix` does this itself; a trainer calls it up front for a later phase's types, so
        that a checkpoint taken in that phase restores into a sampler that has them.
        """
        for t in map(as_sample_type, types):
            if t.name not in self.sample_transforms:
                self._add_transform(t)

    @property
    def sample_types(self) -> list[SampleType]:
        """The types this sampler can draw (its construction's mix, and those added since)."""
        return [SampleType[name] for name in self.sample_transforms]

    def transform(self, sample_type: SampleType) -> SampleTransform:
        """The transform of one type (e.g. ``mixer.transform(SampleType.GOAL).update_confident``)."""
        return self.sample_transforms[SampleType(sample_type).name]

    @property
    def goal(self) -> GoalSample | None:
        """The goal transform, whose :meth:`~torchrl_pp.data.samples.GoalSample.update_confident` the trainer calls."""
        return self.sample_transforms[SampleType.GOAL.name] if SampleType.GOAL.name in self.sample_transforms else None

    def update_confident(self, batch: TensorDictBase, probability: torch.Tensor, *, epoch: int) -> int:
        """Confident-learning hook on a training batch: ``probability`` is the model's ``xi`` per sample.

        Only the batch's goal samples are considered. Returns the number of goals removed.
        """
        if self.goal is None:
            return 0
        m = batch.get(K.SAMPLE_TYPE) == int(SampleType.GOAL)
        if not bool(m.any()):
            return 0
        p = probability.reshape(probability.shape[0], -1)[:, 0]
        return self.goal.update_confident(bin_episode=batch.get(K.BIN_EPISODE)[m],
                                          bin_step=batch.get(K.BIN_STEP)[m],
                                          probability=p[m], epoch=epoch)

    @torch.no_grad()
    def apply_confident_learning(self, model: TensorDictModuleBase | PickPlaceNets, *, threshold: float | None = None,
                                 max_samples: int = 256, epoch: int | None = None,
                                 merge_reward_key: NestedKey = K.MERGE_REWARD) -> int:
        """Run the model on goal samples and remove those it already judges real (paper §III-C).

        Draws up to ``max_samples`` goal samples still in the noise distribution, evaluates
        ``xi = sigmoid(merge logit)`` in eval mode and passes it to
        :meth:`~torchrl_pp.data.samples.GoalSample.update_confident`.

        Args:
            model: the training graph (a TensorDict module reading the windows and writing
                :data:`~torchrl_pp.keys.MERGE_REWARD`) or a :class:`~torchrl_pp.nets.PickPlaceNets`.
            threshold: overrides the goal transform's ``loss_threshold`` (0.7).
            max_samples: goal samples evaluated per call.
            epoch: passed on (``None``: the caller already decided it is time).
            merge_reward_key: where the model writes the merge logit.

        Returns:
            the number of goal samples newly removed.
        """
        goal = self.goal
        if goal is None:
            return 0
        from tensordict.nn import TensorDictModuleBase

        if not isinstance(model, TensorDictModuleBase):
            from torchrl_pp.nets.modules import make_training_graph

            model = make_training_graph(model)
        if threshold is not None:
            goal.loss_threshold = float(threshold)
        self.index.refresh()
        pool = torch.nonzero(goal.eligible(self.index), as_tuple=False).flatten()
        if pool.numel() == 0:
            return 0
        idx = pool[torch.randperm(pool.numel(), generator=self.generator)[:max_samples]]
        src = self.index.data()[idx]
        td = goal(src)
        was_training = model.training
        model.eval()
        try:
            out = model(td.select(goal.tensor_keys.grasp_window, goal.tensor_keys.place_window,
                                  goal.tensor_keys.target_window))
        finally:
            model.train(was_training)
        xi = torch.sigmoid(out.get(merge_reward_key).reshape(-1))
        valid = td.get(goal.tensor_keys.place_valid).reshape(-1)
        return goal.update_confident(bin_episode=td.get(goal.tensor_keys.bin_episode)[valid],
                                     bin_step=td.get(goal.tensor_keys.bin_step)[valid],
                                     probability=xi[valid], epoch=epoch)

    def get_extra_state(self) -> dict:
        # the transforms' streams too, so that a phase killed and resumed draws what it would have drawn
        return {"generator": None if self.generator is None else self.generator.get_state(),
                "transforms": {name: tr.generator.get_state() for name, tr in self.sample_transforms.items()
                               if getattr(tr, "generator", None) is not None}}

    def set_extra_state(self, state: dict) -> None:
        if state.get("generator") is not None:
            if self.generator is None:
                self.generator = torch.Generator()
            self.generator.set_state(state["generator"])
        for name, g in state.get("transforms", {}).items():  # checkpoints from before the transforms' streams were saved have none
            if name in self.sample_transforms and self.sample_transforms[name].generator is not None:
                self.sample_transforms[name].generator.set_state(g)

    def probabilities(self) -> dict[SampleType, float]:
        """``p(i)`` per type with the current store (types without eligible sources get 0)."""
        self.index.refresh()
        avail = self._available()
        w = torch.tensor([self.mix[t] if avail[t] is not None else 0.0 for t in self.mix])
        w = w / w.sum().clamp_min(1e-12)
        return {t: float(p) for t, p in zip(self.mix, w)}

    def _available(self):
        out = {}
        for t in self.mix:
            elig = self.transform(t).eligible(self.index)
            idx = torch.nonzero(elig, as_tuple=False).flatten()
            out[t] = idx if idx.numel() else None
        return out

    @torch.no_grad()
    def sample(self, batch_size: int | None = None) -> TensorDictBase:
        """Draw one training batch.

        Returns:
            a TensorDict of ``batch_size`` samples with the keys of
            :data:`~torchrl_pp.data.samples.TRAINING_KEYS`, ``"index"``, ``bin_episode`` and
            ``bin_step``.
        """
        B = self.batch_size if batch_size is None else int(batch_size)
        self.index.refresh()
        if len(self.index) == 0:
            raise RuntimeError("the transition store is empty")
        avail = self._available()
        types = [t for t in self.mix if avail[t] is not None]
        if not types:
            raise RuntimeError("no sample type has eligible transitions")
        w = torch.tensor([self.mix[t] for t in types])
        counts = largest_remainder(w, B)
        data = self.index.data()
        parts = []
        self.last_counts = {}
        for t, n in zip(types, counts.tolist()):
            if n == 0:
                continue
            pool = avail[t]
            idx = pool[torch.randint(0, pool.numel(), (n,), generator=self.generator)]
            src = data[idx]  # gathers (copies) only these transitions from the memmap
            tr = self.transform(t)
            out = tr(src)
            keys = [getattr(tr.tensor_keys, k) for k in ("grasp_window", "place_window", "target_window",
                    "grasp_label", "contrastive_label", "sample_type", "log_p", "primitive", "place_valid",
                    "grasp_valid")]
            part = out.select(*keys)
            part.set("index", idx)
            part.set(K.BIN_EPISODE, src.get(tr.tensor_keys.bin_episode).reshape(n))
            part.set(K.BIN_STEP, src.get(tr.tensor_keys.bin_step).reshape(n))
            parts.append(part)
            self.last_counts[t] = n
        batch = torch.cat(parts, 0)
        # eq. 1's p(i): the type's share among the samples the NCE terms see (the place-valid ones)
        batch.set(K.LOG_P, type_log_p(batch.get(K.SAMPLE_TYPE), batch.get(K.PLACE_VALID)))
        if self.shuffle:
            batch = batch[torch.randperm(B, generator=self.generator)]
        return batch

    def __iter__(self):
        while True:
            yield self.sample()


# keep the public names the docs refer to importable from here too
__all__ += ["PLACE_VALID", "TRAINING_KEYS"]
