"""Curriculum (paper §III-E): start with single objects, grow the number and kinds over time.

The recipe states stages declaratively; :class:`CurriculumTransform` is a TorchRL env
transform that follows the run's action count and, when a stage ends, calls the base
env's ``configure(num_objects=..., object_set=...)`` and marks that step truncated, so the
collector resets the env into the new stage (the self-supervised env never ends by itself).

The count is the run's stored actions where the trainer shares it (``run_actions``, a
:class:`SharedActionCount` the learner sets after each stored batch and every collector process maps). An env's
own steps are not that count: a TorchRL ``multi_async`` worker whose learner is slower than it collects batches
that nobody takes and drops them, so its steps run ahead of the stored actions. Without ``run_actions`` (an env
used on its own, Ray actors), each transform counts its env's steps and a worker's share of a stage boundary is
``until_actions / W``.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.envs.transforms import Transform


class SharedActionCount:
    """A run's stored-action count in a one-number file that every process maps (``torch.from_file``, shared).

    It pickles as its path, so a collector process that receives it (TorchRL sends env factories with
    cloudpickle, which would copy a tensor) maps the same file and sees each new count.

    Args:
        path: the file (8 bytes; made, holding 0, where missing).

    Examples:
        >>> import os, pickle, tempfile
        >>> count = SharedActionCount(os.path.join(tempfile.mkdtemp(), "count"))
        >>> other = pickle.loads(pickle.dumps(count))
        >>> count.fill_(250)
        >>> int(other)
        250
    """

    def __init__(self, path):
        self.path = str(path)
        if not os.path.exists(self.path):
            with open(self.path, "wb") as f:
                f.write(bytes(8))
        self._value = torch.from_file(self.path, shared=True, size=1, dtype=torch.int64)

    def __int__(self) -> int:
        return int(self._value[0])

    def fill_(self, actions: int) -> None:
        self._value[0] = int(actions)

    def __reduce__(self):
        return SharedActionCount, (self.path,)


@dataclass
class Stage:
    until_actions: int  # 0: the last stage, forever
    num_objects: int | tuple[int, int]  # a count, or (low, high) drawn at each reset
    object_set: str = ""


def stage_at(stages: list[Stage], actions: int) -> int:
    """Index of the stage that holds action number ``actions`` (0-based)."""
    for i, s in enumerate(stages):
        if s.until_actions == 0 or actions < s.until_actions:
            return i
    return len(stages) - 1


class CurriculumTransform(Transform):
    """Switch the env's object count and set at the recipe's stage boundaries.

    Args:
        stages: the curriculum, in order (``until_actions`` counts the whole run's actions).
        start_actions: actions the run already made (``resume``).
        share: this env's share of the run's actions (``1 / workers``), without ``run_actions``.
        run_actions: the run's stored actions (a :class:`SharedActionCount`, or anything ``int()`` reads,
            e.g. a 0-d tensor); the stage follows it. ``None``: the env's own steps count.

    Examples:
        >>> t = CurriculumTransform([Stage(10, 1), Stage(0, 3)])
        >>> t.current
        0
    """

    def __init__(self, stages: list[Stage], *, start_actions: int = 0, share: float = 1.0,
                 run_actions: SharedActionCount | torch.Tensor | None = None):
        super().__init__(in_keys=[], out_keys=[])
        self.stages, self.share = list(stages), float(share)
        self.register_buffer("local_actions", torch.tensor(int(start_actions * self.share)))
        self.run_actions = run_actions
        self.current = stage_at(self.stages, self._run_actions() if run_actions is not None else int(start_actions))
        self._applied = None

    def _run_actions(self) -> int:
        if self.run_actions is not None:
            return int(self.run_actions)
        return int(round(int(self.local_actions) / self.share))

    def _configure_env(self) -> None:
        base = self.parent.base_env if self.parent is not None else None
        if base is None or self._applied == self.current:
            return
        s = self.stages[self.current]
        kwargs = {"num_objects": s.num_objects}
        if s.object_set:
            kwargs["object_set"] = s.object_set
        base.configure(**kwargs)
        self._applied = self.current

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset

    def _reset_env_preprocess(self, tensordict):
        self._configure_env()
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self.local_actions += 1
        new = stage_at(self.stages, self._run_actions())
        if new != self.current:
            self.current = new
            self._configure_env()
            # end the episode here: the collector's reset then builds the new stage's scene
            for key in ("truncated", "done"):
                if key in next_tensordict.keys():
                    next_tensordict.set(key, torch.ones_like(next_tensordict.get(key)))
        return next_tensordict
