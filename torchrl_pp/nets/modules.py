"""The nets as TensorDict modules: each net on windows read from and written to tensordict keys, and the
training graph that chains them for the loss (keys from :mod:`torchrl_pp.keys`).

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_pp.nets import NetConfig, make_grasp_module
    >>> make_grasp_module(config=NetConfig(width=0.25))(TensorDict({"grasp_window": torch.rand(2, 1, 32, 32)}, [2]))["grasp_reward"].shape
    torch.Size([2, 4])
"""
from __future__ import annotations

from typing import TYPE_CHECKING

from tensordict.nn import TensorDictModule, TensorDictSequential

from torchrl_pp.keys import (
    GRASP_EMBEDDING,
    GRASP_REWARD,
    GRASP_WINDOW,
    MATCH_REWARD,
    MERGE_REWARD,
    PLACE_EMBEDDING,
    PLACE_REWARD,
    PLACE_WINDOW,
    TARGET_WINDOW,
)
from torchrl_pp.nets.networks import GraspNet, MergeNet, NetConfig, PickPlaceNets, PlaceNet, WindowMatchNet

if TYPE_CHECKING:
    from collections.abc import Sequence

    from tensordict.utils import NestedKey

__all__ = ["make_grasp_module", "make_place_module", "make_merge_module", "make_match_module", "make_training_graph"]


def make_grasp_module(net: GraspNet | None = None, *, config: NetConfig | None = None,
                      in_key: NestedKey = GRASP_WINDOW,
                      out_keys: Sequence[NestedKey] = (GRASP_REWARD, GRASP_EMBEDDING)) -> TensorDictModule:
    """The Grasp NN on windows as a :class:`~tensordict.nn.TensorDictModule`.

    Args:
        net: a :class:`GraspNet` (a new one from ``config`` when omitted).
        config: used only when ``net`` is omitted.
        in_key: the window key, ``(..., C, 32, 32)``.
        out_keys: keys of the psi logits ``(..., P)`` and ``z_g`` ``(..., E)``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> m = make_grasp_module(config=NetConfig(width=0.25))
        >>> td = m(TensorDict({"grasp_window": torch.rand(3, 1, 32, 32)}, [3]))
        >>> td["grasp_reward"].shape
        torch.Size([3, 4])
    """
    net = net if net is not None else GraspNet(config)
    return TensorDictModule(net, in_keys=[in_key], out_keys=list(out_keys))


def make_place_module(net: PlaceNet | None = None, *, config: NetConfig | None = None,
                      in_keys: Sequence[NestedKey] = (PLACE_WINDOW, TARGET_WINDOW),
                      out_keys: Sequence[NestedKey] = (PLACE_REWARD, PLACE_EMBEDDING)) -> TensorDictModule:
    """The Place NN on (place-before, target) windows as a TensorDictModule.

    Args:
        net: a :class:`PlaceNet` (a new one from ``config`` when omitted).
        config: used only when ``net`` is omitted.
        in_keys: place-before window and target (result or noise/goal) window keys.
        out_keys: keys of the xi_p logit ``(..., 1)`` and ``z_p`` ``(..., E)``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> m = make_place_module(config=NetConfig(width=0.25))
        >>> w = torch.rand(3, 1, 32, 32)
        >>> m(TensorDict({"place_window": w, "target_window": w}, [3]))["place_reward"].shape
        torch.Size([3, 1])
    """
    net = net if net is not None else PlaceNet(config)
    return TensorDictModule(net, in_keys=list(in_keys), out_keys=list(out_keys))


def make_merge_module(net: MergeNet | None = None, *, config: NetConfig | None = None,
                      in_keys: Sequence[NestedKey] = (GRASP_EMBEDDING, PLACE_EMBEDDING),
                      out_key: NestedKey = MERGE_REWARD) -> TensorDictModule:
    """The Merge NN (``z_g - z_p`` -> xi logit) as a TensorDictModule.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> m = make_merge_module()
        >>> td = TensorDict({"grasp_embedding": torch.rand(3, 48), "place_embedding": torch.rand(3, 48)}, [3])
        >>> m(td)["merge_reward"].shape
        torch.Size([3, 1])
    """
    net = net if net is not None else MergeNet(config)
    return TensorDictModule(net, in_keys=list(in_keys), out_keys=[out_key])


def make_match_module(net: WindowMatchNet | None = None, *, config: NetConfig | None = None,
                      in_keys: Sequence[NestedKey] = (GRASP_WINDOW, PLACE_WINDOW, TARGET_WINDOW),
                      out_key: NestedKey = MATCH_REWARD) -> TensorDictModule:
    """The Window Match NN (three windows -> xi_w logit) as a TensorDictModule.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> m = make_match_module(config=NetConfig(width=0.25))
        >>> w = torch.rand(3, 1, 32, 32)
        >>> m(TensorDict({"grasp_window": w, "place_window": w, "target_window": w}, [3]))["match_reward"].shape
        torch.Size([3, 1])
    """
    net = net if net is not None else WindowMatchNet(config)
    return TensorDictModule(net, in_keys=list(in_keys), out_keys=[out_key])


def make_training_graph(nets: PickPlaceNets | None = None, *, config: NetConfig | None = None,
                        grasp_window_key: NestedKey = GRASP_WINDOW, place_window_key: NestedKey = PLACE_WINDOW,
                        target_window_key: NestedKey = TARGET_WINDOW, grasp_reward_key: NestedKey = GRASP_REWARD,
                        grasp_embedding_key: NestedKey = GRASP_EMBEDDING, place_reward_key: NestedKey = PLACE_REWARD,
                        place_embedding_key: NestedKey = PLACE_EMBEDDING, merge_reward_key: NestedKey = MERGE_REWARD,
                        match_reward_key: NestedKey = MATCH_REWARD) -> TensorDictSequential:
    """Grasp, Place and Merge NN on windows, chained: all heads for the loss.

    With a Window Match NN (``NetConfig(window_match=True)``) it runs last and writes ``match_reward_key``.

    Args:
        nets: a :class:`PickPlaceNets` whose parameters the graph shares (new when omitted).
        config: used only when ``nets`` is omitted.
        *_key: the tensordict keys read and written (defaults from :mod:`torchrl_pp.keys`).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> g = make_training_graph(config=NetConfig(width=0.25))
        >>> w = torch.rand(4, 1, 32, 32)
        >>> td = g(TensorDict({"grasp_window": w, "place_window": w, "target_window": w}, [4]))
        >>> td["grasp_reward"].shape, td["place_reward"].shape, td["merge_reward"].shape
        (torch.Size([4, 4]), torch.Size([4, 1]), torch.Size([4, 1]))
    """
    nets = nets if nets is not None else PickPlaceNets(config)
    modules = [
        make_grasp_module(nets.grasp, in_key=grasp_window_key, out_keys=(grasp_reward_key, grasp_embedding_key)),
        make_place_module(nets.place, in_keys=(place_window_key, target_window_key),
                          out_keys=(place_reward_key, place_embedding_key)),
        make_merge_module(nets.merge, in_keys=(grasp_embedding_key, place_embedding_key), out_key=merge_reward_key),
    ]
    if getattr(nets, "match", None) is not None:
        modules.append(make_match_module(nets.match, in_keys=(grasp_window_key, place_window_key, target_window_key),
                                         out_key=match_reward_key))
    return TensorDictSequential(*modules)
