"""An exponential moving average of the weights, kept beside the learner's (``train.ema_decay``).

The placement error in isolation swings from one checkpoint to the next (model_selection); an
average of the last few hundred steps is the usual remedy. With it on, a run writes, selects and
evaluates the average while the learner keeps training its own weights. Measured on the
``paper`` recipe (docs/experiments/2026-12-15-weight-averaging.md), it steadies the checkpoints but
the selected model places no better.
"""
from __future__ import annotations

import torch

from torchrl_pp.errors import UserError


class WeightAverage:
    """An exponential moving average of a module's weights and BatchNorm statistics.

    torch's :class:`~torch.optim.swa_utils.AveragedModel` with the EMA rule, bound to the module
    it follows, with ``state_dict`` / ``load_state_dict`` so that a TorchRL ``Checkpoint`` saves it.

    Args:
        source: the module being trained.
        decay: weight of the old average at each update (0.995: about the last 200 steps).

    Examples:
        >>> net = torch.nn.Linear(2, 1)
        >>> avg = WeightAverage(net, decay=0.9)
        >>> avg.update()
        >>> torch.equal(avg.module.weight, net.weight)  # the first update copies
        True
    """

    def __init__(self, source: torch.nn.Module, *, decay: float):
        from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

        self.source = source
        self.averaged = AveragedModel(source, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)

    @property
    def module(self) -> torch.nn.Module:
        return self.averaged.module

    @property
    def updates(self) -> int:
        """Updates averaged so far (0: the average holds no weights yet)."""
        return int(self.averaged.n_averaged)

    def update(self) -> None:
        self.averaged.update_parameters(self.source)

    def state_dict(self):
        return self.averaged.state_dict()

    def load_state_dict(self, state):
        self.averaged.load_state_dict(state)


def make_weight_average(nets, *, decay: float) -> WeightAverage | None:
    """The run's :class:`WeightAverage`, or ``None`` when ``train.ema_decay`` is 0."""
    if not 0.0 <= decay < 1.0:
        raise UserError(f"train.ema_decay must be in [0, 1), got {decay}.", "use e.g. train.ema_decay=0.995, or 0 for off")
    return WeightAverage(nets, decay=decay) if decay > 0 else None


def served(nets, ema: WeightAverage | None):
    """The weights a run writes, selects and evaluates: the average once it holds any update.

    Before its first update (a fresh run before training starts, or a run resumed from a
    checkpoint without an average) the average is not yet the learner's, so the learner serves.
    """
    return ema.module if ema is not None and ema.updates > 0 else nets
