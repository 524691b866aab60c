"""Grasp, Place and Merge networks of Berscheid et al. (RA-L 2020, §III-C, Fig. 3).

All three nets return **logits**: the loss applies sigmoid/BCE, the inference sigmoid.
The two fully-convolutional nets (FCNNs) are built from the authors' block,
``3x3 valid conv -> LeakyReLU -> BatchNorm -> Dropout``, with a trunk shared by a reward
branch and an embedding branch (layer sizes: the authors' open-sourced code). On a ``32 x 32`` window
both heads are ``1 x 1``; on a whole ``110 x 110`` canvas they give the dense maps of the
paper's Fig. 4 (grasp ``40 x 40`` at stride 2, place ``79 x 79``).

Every net accepts any number of leading batch dimensions (including none), so the
:class:`~tensordict.nn.TensorDictModule` wrappers (:mod:`torchrl_pp.nets.modules`) work on batch shapes ``()``, ``(B,)`` or
``(T, B)`` alike.

Examples:
    >>> import torch
    >>> from torchrl_pp.nets import PickPlaceNets
    >>> nets = PickPlaceNets()
    >>> psi, zg = nets.grasp(torch.rand(8, 1, 32, 32))
    >>> xi_p, zp = nets.place(torch.rand(8, 1, 32, 32), torch.rand(8, 1, 32, 32))
    >>> xi = nets.merge(zg, zp)
    >>> psi.shape, zg.shape, xi_p.shape, xi.shape
    (torch.Size([8, 4]), torch.Size([8, 48]), torch.Size([8, 1]), torch.Size([8, 1]))
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import torch
from torch import nn

__all__ = [
    "NetConfig",
    "ConvBlock",
    "FCNN",
    "GraspNet",
    "PlaceNet",
    "MergeNet",
    "WindowMatchNet",
    "MERGE_INPUTS",
    "merge_features",
    "PickPlaceNets",
]


# What the Merge NN sees of z_g and z_p, and how wide that is in units of the embedding size.
MERGE_INPUTS = {"difference": 1, "difference_product": 2, "concat": 2}


def merge_features(grasp_embedding: torch.Tensor, place_embedding: torch.Tensor, kind: str) -> torch.Tensor:
    """The Merge NN's input from ``z_g`` and ``z_p`` (broadcast against each other).

    ``"difference"`` is the paper's ``z_g - z_p``. It can only compare the two embeddings
    coordinate by coordinate through their difference; ``"difference_product"`` adds
    ``z_g * z_p`` (bilinear terms, e.g. a dot product), ``"concat"`` hands the MLP both.

    Examples:
        >>> import torch
        >>> merge_features(torch.ones(2, 3), torch.zeros(1, 3), "difference_product").shape
        torch.Size([2, 6])
    """
    d = grasp_embedding - place_embedding
    if kind == "difference":
        return d
    zg, zp = torch.broadcast_tensors(grasp_embedding, place_embedding)
    if kind == "difference_product":
        return torch.cat([d, zg * zp], -1)
    if kind == "concat":
        return torch.cat([zg, zp], -1)
    raise ValueError(f"merge_input {kind!r} is none of {', '.join(MERGE_INPUTS)}")


@dataclass
class NetConfig:
    """Configuration of the three nets; the defaults are the paper's (its §III-C and the authors' code).

    Stored in checkpoints (:meth:`PickPlaceNets.checkpoint`) so a net can be rebuilt.

    Args:
        in_channels: channels **per image** (1 depth, 4 RGBD). The Place NN sees two images.
        primitives: grasp primitives (pre-shaped openings), one grasp logit each.
        embedding_size: size of ``z_g`` and ``z_p`` (48).
        width: multiplier on every hidden channel count (0.25 makes a fast test net).
        dropout: dropout of trunks and embedding branches (0.35).
        reward_dropout: dropout of the reward branches (0.5).
        merge_dropout: dropout of the Merge NN (0.2).
        negative_slope: LeakyReLU slope. 0.3 is the Keras default, which the authors'
            Keras code used; PyTorch's default would be 0.01.
        merge_hidden: hidden sizes of the Merge NN (128, 128, 64).
        merge_input: what the Merge NN sees of the two embeddings (:data:`MERGE_INPUTS`):
            ``"difference"`` ``z_g - z_p`` (the paper), ``"difference_product"``
            ``[z_g - z_p, z_g * z_p]`` or ``"concat"`` ``[z_g, z_p]``.
        window_match: add a :class:`WindowMatchNet` (ours, not the paper's): it compares
            the grasp window with the place pair pixel by pixel, and the inference can
            re-rank the best pairs with it (``PickPlacePolicy(rerank_top=K)``).

    Examples:
        >>> NetConfig(width=0.5).to_dict()["width"]
        0.5
    """

    in_channels: int = 1
    primitives: int = 4
    embedding_size: int = 48
    width: float = 1.0
    dropout: float = 0.35
    reward_dropout: float = 0.5
    merge_dropout: float = 0.2
    negative_slope: float = 0.3
    merge_hidden: tuple = (128, 128, 64)
    merge_input: str = "difference"
    window_match: bool = False

    def __post_init__(self):
        if self.merge_input not in MERGE_INPUTS:
            raise ValueError(f"merge_input {self.merge_input!r} is none of {', '.join(MERGE_INPUTS)}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "NetConfig":
        d = dict(d)
        if "merge_hidden" in d:
            d["merge_hidden"] = tuple(d["merge_hidden"])
        return cls(**d)


def _w(c: int, width: float) -> int:
    return max(1, int(round(c * width)))


class Dropout(nn.Dropout):
    """Element-wise dropout with the mask drawn from 16-bit random integers.

    The same layer as :class:`torch.nn.Dropout` (each element zeroed with probability ``p``,
    the others scaled by ``1 / (1 - p)``, identity in eval mode; no parameters, so state dicts
    are unchanged), with ``p`` rounded to a multiple of 1/32768. Why: on the CPU, torch's
    Bernoulli draw makes dropout cost as much as the convolutions of a training step
    (measured with ``bench/bench_train.py``); one ``int32`` draw gives two 15-bit uniforms,
    a mask, a compare and a multiply make the mask, several times faster.

    Examples:
        >>> import torch
        >>> d = Dropout(0.35).train()
        >>> x = torch.ones(100_000)
        >>> y = d(x)
        >>> round(float((y == 0).float().mean()), 2), round(float(y.max()), 4)
        (0.35, 1.5385)
        >>> bool((d.eval()(x) == x).all())
        True
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        if self.p >= 1.0:
            return x * 0.0
        n = x.numel()
        # random_() fills an int32 with 31 random bits: its two 16-bit halves hold 15 uniform bits each
        bits = torch.empty((n + 1) // 2, dtype=torch.int32, device=x.device).random_()
        u15 = bits.view(torch.int16)[:n].view(x.shape).bitwise_and(0x7FFF)
        threshold = int(round(self.p * 32768))
        return x * (u15 >= threshold) * (32768 / (32768 - threshold))


class ConvBlock(nn.Sequential):
    """The authors' block: ``k x k`` valid conv -> LeakyReLU -> BatchNorm -> Dropout.

    BatchNorm after the activation is what the authors' code does; at eval it is an affine
    map of the *next* conv's input, which :func:`fold_batchnorm` folds into that conv
    (exact, because valid convolutions have no zero padding for the shift to leak into).
    """

    def __init__(self, cin: int, cout: int, *, kernel_size: int = 3, stride: int = 1,
                 negative_slope: float = 0.3, dropout: float = 0.0):
        super().__init__(
            nn.Conv2d(cin, cout, kernel_size, stride=stride),
            nn.LeakyReLU(negative_slope),
            nn.BatchNorm2d(cout),
            Dropout(dropout),
        )


def _stack(cin: int, spec: Sequence, *, slope: float, dropout: float, width: float):
    """Blocks from a spec of ``channels`` or ``(channels, kernel, stride)``; returns (Sequential, cout)."""
    layers = []
    for s in spec:
        c, k, st = (s, 3, 1) if isinstance(s, int) else s
        c = _w(c, width)
        layers.append(ConvBlock(cin, c, kernel_size=k, stride=st, negative_slope=slope, dropout=dropout))
        cin = c
    return nn.Sequential(*layers), cin


class FCNN(nn.Module):
    """A fully-convolutional net: shared ``trunk``, a ``reward`` and an ``embedding`` branch.

    Each branch ends in a linear ``1 x 1`` conv (the head). :meth:`forward_maps` returns the
    dense maps; :meth:`forward` expects windows whose maps are ``1 x 1`` and squeezes them.

    Attributes:
        stride: output-cell stride in input pixels (2 for the Grasp NN, 1 for the Place NN).
        window: input window side that gives a ``1 x 1`` output (32).
        trunk_window: trunk-feature side one output cell depends on (12 grasp, 20 place),
            used by the fast inference to run the embedding branch on proposals only.
    """

    stride: int = 1
    window: int = 32
    trunk_window: int = 1

    def __init__(self, cin: int, trunk_spec: Sequence[int | tuple[int, int, int]],
                 reward_spec: Sequence[int | tuple[int, int, int]],
                 embedding_spec: Sequence[int | tuple[int, int, int]], reward_out: int, embedding_out: int, *,
                 config: NetConfig):
        super().__init__()
        cfg = config
        self.config = cfg
        self.trunk, ct = _stack(cin, trunk_spec, slope=cfg.negative_slope, dropout=cfg.dropout, width=cfg.width)
        rb, cr = _stack(ct, reward_spec, slope=cfg.negative_slope, dropout=cfg.reward_dropout, width=cfg.width)
        eb, ce = _stack(ct, embedding_spec, slope=cfg.negative_slope, dropout=cfg.dropout, width=cfg.width)
        self.reward = nn.Sequential(*rb, nn.Conv2d(cr, reward_out, 1))
        self.embedding = nn.Sequential(*eb, nn.Conv2d(ce, embedding_out, 1))
        self.in_channels = cin

    def forward_maps(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(N, C, H, W)`` -> reward logits ``(N, R, h, w)`` and embeddings ``(N, E, h, w)``."""
        t = self.trunk(x)
        return self.reward(t), self.embedding(t)

    def _windows(self, x: torch.Tensor):
        lead = x.shape[:-3]
        r, e = self.forward_maps(x.reshape(-1, *x.shape[-3:]))
        if r.shape[-2:] != (1, 1):
            raise ValueError(
                f"{type(self).__name__} expects {self.window}x{self.window} windows, got "
                f"{tuple(x.shape[-2:])}; use forward_maps for whole images"
            )
        return r.reshape(*lead, r.shape[1]), e.reshape(*lead, e.shape[1])


class GraspNet(FCNN):
    """Grasp NN: one grasp-reward logit per primitive (psi) and the embedding ``z_g``.

    Trunk 32, 32/s2, 32; reward branch 48, 48, 64, 64, 64, 2x2 48, 1x1 -> P; embedding
    branch 64, 64, 96, 96, 128, 2x2 128, 1x1 -> 48 (the authors' code).

    Args:
        config: a :class:`NetConfig` (paper defaults when omitted).

    Examples:
        >>> import torch
        >>> net = GraspNet().eval()
        >>> [t.shape for t in net(torch.rand(2, 1, 32, 32))]
        [torch.Size([2, 4]), torch.Size([2, 48])]
        >>> [t.shape for t in net.forward_maps(torch.rand(1, 1, 110, 110))]
        [torch.Size([1, 4, 40, 40]), torch.Size([1, 48, 40, 40])]
    """

    stride = 2
    trunk_window = 12

    def __init__(self, config: NetConfig | None = None):
        cfg = config or NetConfig()
        super().__init__(
            cfg.in_channels,
            [32, (32, 3, 2), 32],
            [48, 48, 64, 64, 64, (48, 2, 1)],
            [64, 64, 96, 96, 128, (128, 2, 1)],
            cfg.primitives,
            cfg.embedding_size,
            config=cfg,
        )

    def forward(self, window: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(..., C, 32, 32)`` -> ``psi`` logits ``(..., P)``, ``z_g`` ``(..., E)``."""
        return self._windows(window)


class PlaceNet(FCNN):
    """Place NN: place-before and target/goal stacked on channels -> ``xi_p`` logit and ``z_p``.

    Trunk 6 x 32; reward branch 32, 32, 48 x 6, 64, 2x2 48, 1x1 -> 1; embedding branch
    48, 48, 64 x 4, 96, 96, 128, 2x2 128, 1x1 -> 48 (the authors' code).

    Args:
        config: a :class:`NetConfig`; the input has ``2 * config.in_channels`` channels.

    Examples:
        >>> import torch
        >>> net = PlaceNet().eval()
        >>> [t.shape for t in net(torch.rand(2, 1, 32, 32), torch.rand(2, 1, 32, 32))]
        [torch.Size([2, 1]), torch.Size([2, 48])]
        >>> [t.shape for t in net.forward_maps(torch.rand(1, 2, 110, 110))]
        [torch.Size([1, 1, 79, 79]), torch.Size([1, 48, 79, 79])]
    """

    stride = 1
    trunk_window = 20

    def __init__(self, config: NetConfig | None = None):
        cfg = config or NetConfig()
        super().__init__(
            2 * cfg.in_channels,
            [32] * 6,
            [32, 32] + [48] * 6 + [64, (48, 2, 1)],
            [48, 48, 64, 64, 64, 64, 96, 96, 128, (128, 2, 1)],
            1,
            cfg.embedding_size,
            config=cfg,
        )

    def forward(self, place_window: torch.Tensor,
                target_window: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``(..., C, 32, 32)`` twice (or one pre-stacked ``(..., 2C, 32, 32)``) -> ``(..., 1)``, ``(..., E)``."""
        x = place_window if target_window is None else torch.cat([place_window, target_window], -3)
        return self._windows(x)


class MergeNet(nn.Module):
    """Merge NN: ``z_g - z_p`` -> dense 128, 128, 64 (LeakyReLU, BatchNorm, Dropout 0.2) -> 1 logit (xi).

    With ``config.merge_input`` other than ``"difference"`` it sees more of the two embeddings
    (:func:`merge_features`). Weights of a ``"difference"`` net load into such a net and give
    the same logits (its first layer is widened so that the new inputs start without effect),
    so a trained model can be trained on with the wider input.

    Args:
        config: a :class:`NetConfig`.

    Examples:
        >>> import torch
        >>> MergeNet().eval()(torch.rand(5, 48), torch.rand(5, 48)).shape
        torch.Size([5, 1])
        >>> paper = MergeNet().eval()
        >>> wider = MergeNet(NetConfig(merge_input="difference_product")).eval()
        >>> _ = wider.load_state_dict(paper.state_dict())
        >>> zg, zp = torch.rand(5, 48), torch.rand(5, 48)
        >>> bool(torch.allclose(paper(zg, zp), wider(zg, zp), atol=1e-5))
        True
    """

    def __init__(self, config: NetConfig | None = None):
        super().__init__()
        cfg = config or NetConfig()
        self.config = cfg
        self.merge_input = cfg.merge_input
        layers, cin = [], cfg.embedding_size * MERGE_INPUTS[cfg.merge_input]
        for h in cfg.merge_hidden:
            h = _w(h, cfg.width)
            layers += [nn.Linear(cin, h), nn.LeakyReLU(cfg.negative_slope), nn.BatchNorm1d(h),
                       Dropout(cfg.merge_dropout)]
            cin = h
        layers.append(nn.Linear(cin, 1))
        self.mlp = nn.Sequential(*layers)

    def forward(self, grasp_embedding: torch.Tensor, place_embedding: torch.Tensor) -> torch.Tensor:
        """``(..., E)`` twice (broadcast) -> ``(..., 1)`` logits."""
        x = merge_features(grasp_embedding, place_embedding, self.merge_input)
        lead = x.shape[:-1]
        return self.mlp(x.reshape(-1, x.shape[-1])).reshape(*lead, 1)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # A "difference" net's first layer W maps z_g - z_p. Widened function-preservingly:
        # [W, 0] for [z_g - z_p, z_g * z_p], [W, -W] for [z_g, z_p].
        key = prefix + "mlp.0.weight"
        w = state_dict.get(key)
        want = self.mlp[0].in_features
        if w is not None and w.ndim == 2 and w.shape[1] * 2 == want and self.merge_input != "difference":
            extra = torch.zeros_like(w) if self.merge_input == "difference_product" else -w
            state_dict[key] = torch.cat([w, extra], 1)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


class WindowMatchNet(nn.Module):
    """Window Match NN (ours): grasp window, place-before and target windows stacked -> one logit (xi_w).

    The paper's Merge NN compares the grasp and the place only through two 48-number
    embeddings, and it ranks turns below about 45 deg no better than chance
    (``docs/experiments/2026-12-16-merge-nn-rotation.md``). This net sees the three ``32 x 32``
    windows themselves, so it can compare the object's footprint in the gripper with the one the
    goal shows at the place, pixel by pixel. It is trained with the Merge NN's term and samples
    (:class:`~torchrl_pp.objectives.loss.PickPlaceLoss`, ``loss_match``) and is too costly for the
    inference's ``N x N`` pairs, so the policy scores only the best pairs with it.

    Blocks as the FCNNs' (valid conv, LeakyReLU, BatchNorm) without Dropout: its training
    draws no random numbers, so adding it leaves the other nets' training as it was.
    Conv 32, 32, 64/s2, 64, 64/s2, 64 -> dense 128 -> 1.

    Args:
        config: a :class:`NetConfig` (``in_channels`` per image, ``width``, ``negative_slope``).

    Examples:
        >>> import torch
        >>> net = WindowMatchNet().eval()
        >>> w = torch.rand(5, 1, 32, 32)
        >>> net(w, w, w).shape
        torch.Size([5, 1])
    """

    def __init__(self, config: NetConfig | None = None):
        super().__init__()
        cfg = config or NetConfig()
        self.config = cfg
        self.features, c = _stack(3 * cfg.in_channels, [32, 32, (64, 3, 2), 64, (64, 3, 2), 64],
                                  slope=cfg.negative_slope, dropout=0.0, width=cfg.width)
        for block in self.features:  # no Dropout module at all: not even p = 0 draws
            del block[3]
        h = _w(128, cfg.width)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(c * 3 * 3, h), nn.LeakyReLU(cfg.negative_slope),
                                  nn.BatchNorm1d(h), nn.Linear(h, 1))

    def forward(self, grasp_window: torch.Tensor, place_window: torch.Tensor,
                target_window: torch.Tensor) -> torch.Tensor:
        """``(..., C, 32, 32)`` three times -> ``(..., 1)`` logits."""
        x = torch.cat([grasp_window, place_window, target_window], -3)
        lead = x.shape[:-3]
        return self.head(self.features(x.reshape(-1, *x.shape[-3:]))).reshape(*lead, 1)


class PickPlaceNets(nn.Module):
    """The three nets in one module, rebuildable from its :class:`NetConfig`.

    Args:
        config: a :class:`NetConfig` or a dict of its fields.

    Examples:
        >>> nets = PickPlaceNets(NetConfig(width=0.25))
        >>> ckpt = nets.checkpoint()
        >>> again = PickPlaceNets.from_checkpoint(ckpt)
        >>> again.config.width
        0.25
    """

    def __init__(self, config: NetConfig | dict | None = None):
        super().__init__()
        if isinstance(config, dict):
            config = NetConfig.from_dict(config)
        self.config = config or NetConfig()
        self.grasp = GraspNet(self.config)
        self.place = PlaceNet(self.config)
        self.merge = MergeNet(self.config)
        self.match = WindowMatchNet(self.config) if self.config.window_match else None

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # A model without a Window Match NN loads into nets with one (also inside a larger
        # module, e.g. a policy): the net keeps its fresh weights, to be trained before the
        # policy re-ranks with it.
        if self.match is not None and not any(k.startswith(prefix + "match.") for k in state_dict):
            state_dict.update({f"{prefix}match.{k}": v for k, v in self.match.state_dict().items()})
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def checkpoint(self) -> dict:
        """``{"config": dict, "state_dict": ...}``: what :meth:`from_checkpoint` needs."""
        return {"config": self.config.to_dict(), "state_dict": self.state_dict()}

    @classmethod
    def from_checkpoint(cls, ckpt: dict, *, map_location: str | torch.device | None = None) -> "PickPlaceNets":
        """Rebuild from :meth:`checkpoint`'s dict (or a path to a ``torch.save`` of it)."""
        if not isinstance(ckpt, dict):
            ckpt = torch.load(ckpt, map_location=map_location, weights_only=False)
        nets = cls(ckpt["config"])
        nets.load_state_dict(ckpt["state_dict"])
        return nets
