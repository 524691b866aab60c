"""The training sampler a recipe describes: its ``train`` section's sample mix, jiggle ranges and shares.

The trainer draws its batches from it, and ``torchrl-pp audit`` audits a run's store with the same one.

Examples:
    >>> from torchrl_pp.config import RecipeConfig
    >>> from torchrl_pp.data.recipe_sampler import make_training_sampler
    >>> make_training_sampler(RecipeConfig(), None).batch_size  # no source: check the recipe only
    64
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from tensordict import TensorDict

from torchrl_pp.config.recipe import RecipeConfig
from torchrl_pp.data.buffer import TrainingSampler
from torchrl_pp.data.samples import check_share
from torchrl_pp.errors import UserError
from torchrl_pp.keys import SampleType

if TYPE_CHECKING:
    from tensordict import TensorDictBase
    from torchrl.data import ReplayBuffer, Storage

    from torchrl_pp.data.samples import TransitionIndex

__all__ = ["make_training_sampler", "sample_options"]


def make_training_sampler(cfg: RecipeConfig,
                          source: TransitionIndex | ReplayBuffer | Storage | TensorDictBase | None) -> TrainingSampler:
    """The sampler of the paper's types with the recipe's mix and jiggle ranges (``source=None``: validate only,
    the offline phase's mix too)."""
    try:  # without a source: an empty store, which the sampler's checks of the mix and options need no rows of
        sampler = TrainingSampler(TensorDict({}, batch_size=[0]) if source is None else source,
                                  mix=cfg.train.sample_mix, batch_size=cfg.train.batch_size, seed=cfg.run.seed,
                                  transform_options=sample_options(cfg))
    except ValueError as e:  # the mix, the jiggle ranges or a share
        raise UserError(f"bad training samples: {str(e).splitlines()[0]}.",
                        "fix train.sample_mix, train.jiggle_mode, train.jiggle_max, train.jiggle_turn_only, train.jiggle_move_only, "
                        "train.half_turn, train.offline_half_turn or train.grasp_jiggle_flip") from None
    if cfg.train.offline_sample_mix:
        try:
            if source is None:
                sampler.set_mix(cfg.train.offline_sample_mix)
            else:  # the offline phase's own types exist from the start (seeded after the others), so a
                sampler.add_types(cfg.train.offline_sample_mix)  # checkpoint of that phase restores into them
        except ValueError as e:
            raise UserError(f"bad train.offline_sample_mix: {str(e).splitlines()[0]}.",
                            "give sample types with weights >= 0, or {} for the collection's mix") from None
    return sampler


def sample_options(cfg: RecipeConfig) -> dict:
    """The sample transforms' options from the recipe's ``train`` section, per type."""
    check_share("grasp_jiggle_flip", cfg.train.grasp_jiggle_flip)  # also when the mix has no grasp jiggle
    if cfg.train.offline_half_turn != -1:
        check_share("offline_half_turn", cfg.train.offline_half_turn)
    options = {t.name.lower(): {"half_turn": cfg.train.half_turn} for t in SampleType}
    options["augmented_hindsight"].update(mode=tuple(cfg.train.jiggle_mode), maximum=tuple(cfg.train.jiggle_max),
                                          turn_only=cfg.train.jiggle_turn_only, move_only=cfg.train.jiggle_move_only,
                                          log_uniform=cfg.train.jiggle_log_uniform)
    options["turn_jiggle"].update(mode=tuple(cfg.train.jiggle_mode), maximum=tuple(cfg.train.jiggle_max))
    options["grasp_jiggle"].update(flip=cfg.train.grasp_jiggle_flip)
    return options
