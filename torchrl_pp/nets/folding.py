"""Eval-time BatchNorm folding: an inference copy of a net with each BatchNorm folded into the next
conv or linear layer and Dropout removed (exact with valid convolutions, up to float rounding).
"""
from __future__ import annotations

import copy

import torch
from torch import nn

from torchrl_pp.nets.networks import FCNN, ConvBlock, MergeNet

__all__ = ["fold_batchnorm"]


def _bn_affine(bn: nn.modules.batchnorm._BatchNorm):
    scale = bn.weight.detach() / torch.sqrt(bn.running_var + bn.eps) if bn.affine else 1.0 / torch.sqrt(bn.running_var + bn.eps)
    shift = (bn.bias.detach() if bn.affine else 0.0) - bn.running_mean * scale
    return scale, shift


def _fold_into(layer: nn.Module, scale: torch.Tensor, shift: torch.Tensor) -> nn.Module:
    """A copy of conv/linear ``layer`` computing ``layer(scale * x + shift)`` (per input channel)."""
    layer = copy.deepcopy(layer)
    W = layer.weight.detach()
    shape = (1, -1) + (1,) * (W.dim() - 2)
    bias = layer.bias.detach() if layer.bias is not None else torch.zeros(W.shape[0])
    new_bias = bias + (W * shift.view(shape)).sum(dim=tuple(range(1, W.dim())))
    layer.weight = nn.Parameter(W * scale.view(shape), requires_grad=False)
    layer.bias = nn.Parameter(new_bias, requires_grad=False)
    return layer


def _fold_sequence(layers, pending=None):
    """Flatten blocks, drop Dropout, fold each BatchNorm into the next conv/linear.

    Returns (folded layers, pending affine left after the last layer or None).
    """
    if isinstance(layers, nn.Module) and not isinstance(layers, nn.Sequential):
        layers = [layers]  # a custom branch made of one layer
    flat = []
    for m in layers:
        if isinstance(m, (ConvBlock, nn.Sequential)):
            flat.extend(m)
        else:
            flat.append(m)
    out = []
    for m in flat:
        if isinstance(m, nn.Dropout):
            continue
        if isinstance(m, nn.modules.batchnorm._BatchNorm):
            s, b = _bn_affine(m)
            if pending is not None:  # two BNs in a row: compose
                s0, b0 = pending
                s, b = s0 * s, b0 * s + b
            pending = (s, b)
            continue
        if isinstance(m, nn.LeakyReLU):  # acts on a fresh conv output: in place saves a copy
            out.append(nn.LeakyReLU(m.negative_slope, inplace=True))
            continue
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            if pending is not None:
                m = _fold_into(m, *pending)
                pending = None
            else:
                m = copy.deepcopy(m)
                for p in m.parameters():
                    p.requires_grad_(False)
        out.append(m)
    return out, pending


class _FoldedFCNN(nn.Module):
    """Eval-only FCNN with BatchNorm folded into the convs; same interface as :class:`FCNN`."""

    def __init__(self, net: FCNN):
        super().__init__()
        self.stride, self.window, self.trunk_window = net.stride, net.window, net.trunk_window
        trunk, pending = _fold_sequence(net.trunk)
        # The trunk's last BN is an input affine of *both* branches: fold it into each.
        reward, _ = _fold_sequence(net.reward, pending)
        emb, _ = _fold_sequence(net.embedding, pending)
        self.trunk, self.reward, self.embedding = nn.Sequential(*trunk), nn.Sequential(*reward), nn.Sequential(*emb)
        self.in_channels = getattr(net, "in_channels", None)

    forward_maps = FCNN.forward_maps


class _FoldedMerge(nn.Module):
    def __init__(self, net: MergeNet):
        super().__init__()
        self.merge_input = net.merge_input
        layers, _ = _fold_sequence(net.mlp)
        self.mlp = nn.Sequential(*layers)

    forward = MergeNet.forward


def fold_batchnorm(net: nn.Module) -> nn.Module:
    """An eval-only copy of a :class:`GraspNet`, :class:`PlaceNet` or :class:`MergeNet` with
    BatchNorm folded into the following conv/linear and Dropout removed.

    The authors' block puts BatchNorm *after* LeakyReLU, so each BN is an affine map of the
    next layer's input: ``W (a x + b) + c = (W a) x + (W b + c)``. With valid convolutions
    (no zero padding) this is exact, up to float rounding.

    Examples:
        >>> import torch
        >>> from torchrl_pp.nets import GraspNet, NetConfig
        >>> net = GraspNet(NetConfig(width=0.25)).eval()
        >>> x = torch.rand(2, 1, 40, 40)
        >>> ref, f = net.forward_maps(x), fold_batchnorm(net).forward_maps(x)
        >>> bool(torch.allclose(ref[0], f[0], atol=1e-4))
        True
    """
    if isinstance(net, FCNN) or all(hasattr(net, a) for a in ("trunk", "reward", "embedding", "stride")):
        return _FoldedFCNN(net).eval()
    if isinstance(net, MergeNet):
        return _FoldedMerge(net).eval()
    raise TypeError(f"cannot fold {type(net).__name__}")
