"""Several sample types in one TorchRL replay buffer: a transform that mixes them.

A sample-type transform (:mod:`torchrl_pp.data.samples`) turns every transition of a batch into a
sample of its one type. Stacking two of them in a buffer (``Compose(HindsightSample(),
AugmentedHindsightSample())``) would make the second overwrite the first, so the sample types
refuse that with a one-line error. :class:`SampleMix` is the way to mix them inside a buffer:
it shares each sampled batch out among its types in proportion to their weights and lets each
type's transform write its share, so the batch size stays as TorchRL's
:class:`~torchrl.data.TensorDictReplayBuffer` needs it. Eq. 1's ``log p(i)`` is left to
:class:`~torchrl_pp.objectives.loss.PickPlaceLoss`, which takes it over the batch's place-valid samples.

:class:`~torchrl_pp.data.buffer.TrainingSampler` does more (it draws each type's sources among the
transitions that can make it, e.g. successful grasps with a later step for further
hindsight); here every row is a transition the buffer's sampler drew, and a type that cannot
use it marks the sample invalid (:data:`~torchrl_pp.data.samples.PLACE_VALID`).

Examples:
    >>> import tempfile
    >>> from torchrl.data import LazyMemmapStorage, TensorDictReplayBuffer
    >>> storage = LazyMemmapStorage(64, scratch_dir=tempfile.mkdtemp())
    >>> rb = TensorDictReplayBuffer(storage=storage, batch_size=12)
    >>> rb = rb.append_transform(SampleMix({"hindsight": 1, "augmented_hindsight": 2}, source=rb, seed=0))
    >>> import torch
    >>> from tensordict import TensorDict
    >>> n = 32  # transitions, bin episodes of 4 actions: each grasps a box and puts it at the place pose (the centre)
    >>> empty = torch.zeros(n, 1, 110, 110); box = empty.clone(); box[..., 45:65, 50:60] = 0.02
    >>> pose, yes = torch.tensor([0.0, 0.0, 0.02, 0.0]).repeat(n, 1), torch.ones(n, 1, dtype=torch.bool)
    >>> data = TensorDict({"grasp_image": box, "place_image": empty, "goal_image": box, "action": {
    ...     "grasp_pose": pose, "grasp_primitive": torch.zeros(n, dtype=torch.long), "place_pose": pose.clone()},
    ...     "next": {"result_image": box, "grasp_success": yes, "reward": yes.float(),
    ...              "bin_episode": torch.arange(n) // 4, "bin_step": torch.arange(n) % 4}}, [n])
    >>> _ = rb.extend(data)
    >>> sorted(rb.sample()["sample_type"].tolist())
    [0, 0, 0, 0, 3, 3, 3, 3, 3, 3, 3, 3]
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Mapping

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform

from torchrl_pp.data.buffer import as_sample_type, largest_remainder
from torchrl_pp.data.samples import SAMPLE_TRANSFORMS, TRAINING_KEYS, SampleTransform, TransitionIndex, make_generator

if TYPE_CHECKING:
    from torchrl.data import ReplayBuffer, Storage

__all__ = ["SampleMix"]


class SampleMix(Transform):
    """Mix sample types in one batch: each row becomes a sample of one type, in proportion to the weights.

    Args:
        mix: ``{type or its name: weight}`` (weights > 0), or ``{type: SampleTransform}`` pairs
            given as ``{transform: weight}`` keyed by transform instances.
        source: the stored transitions the partnered types (further hindsight, other hindsight,
            other grasp) pair with: the replay buffer itself, its storage, or a TensorDict.
        seed: the share-out's and the default transforms' random streams.

    The counts per type are fixed by largest-remainder rounding of the weights, then shuffled
    over the rows, so every batch has the same composition.
    """

    def __init__(self, mix: Mapping, *, source: TransitionIndex | ReplayBuffer | Storage | TensorDictBase | None = None,
                 seed: int | None = None):
        super().__init__(in_keys=[], out_keys=list(TRAINING_KEYS))
        if not mix:
            raise ValueError("SampleMix needs at least one sample type")
        self.index = None if source is None else (source if isinstance(source, TransitionIndex)
                                                   else TransitionIndex(source))
        self.generator = make_generator(seed)
        transforms, weights = [], []
        for k, (key, w) in enumerate(dict(mix).items()):
            if isinstance(w, bool) or not isinstance(w, (int, float)) or w <= 0:
                raise ValueError(f"SampleMix weights must be numbers > 0, got {key}: {w!r}")
            if isinstance(key, SampleTransform):
                tr = key
            else:
                t = as_sample_type(key)
                tr = SAMPLE_TRANSFORMS[t](seed=None if seed is None else seed + 1 + k)
            if hasattr(tr, "set_source"):
                if self.index is None:
                    raise ValueError(f"{type(tr).__name__} pairs transitions with others: give SampleMix(source=...)")
                tr.set_source(self.index)
            transforms.append(tr)
            weights.append(float(w))
        self.sample_transforms = torch.nn.ModuleList(transforms)
        self.weights = torch.tensor(weights)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        shape = tensordict.batch_size
        flat = tensordict.reshape(-1) if len(shape) != 1 else tensordict
        n = flat.shape[0]
        counts = largest_remainder(self.weights, n)
        order = torch.randperm(n, generator=self.generator)
        if self.index is not None:
            self.index.refresh()
        parts, rows = [], []
        start = 0
        for tr, c in zip(self.sample_transforms, counts.tolist()):
            if c == 0:
                continue
            idx = order[start:start + c]
            start += c
            auto = getattr(tr, "auto_refresh", None)
            if auto is not None:
                tr.auto_refresh = False  # refreshed once above
            out = tr(flat[idx].clone())
            if auto is not None:
                tr.auto_refresh = auto
            parts.append(out.select(*(getattr(tr.tensor_keys, k) for k in (
                "grasp_window", "place_window", "target_window", "grasp_label", "contrastive_label",
                "sample_type", "log_p", "primitive", "place_valid", "grasp_valid"))))
            rows.append(idx)
        samples = torch.cat(parts, 0)
        inverse = torch.empty(n, dtype=torch.long)
        inverse[torch.cat(rows)] = torch.arange(n)
        flat.update(samples[inverse])
        return flat.reshape(shape) if len(shape) != 1 else flat

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.forward(tensordict)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict  # transitions are stored raw

    def extra_repr(self) -> str:
        names = [f"{type(t).__name__}: {float(w):g}" for t, w in zip(self.sample_transforms, self.weights)]
        return ", ".join(names)
