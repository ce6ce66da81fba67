"""Inference copies of the edge CNNs: BatchNorm folded into the convolution before it, channels-last.

At batch 1 on a CPU the EfficientNet towers are dominated by per-op overhead and by 1x1 convolutions
on 3x3 and 6x6 maps, which PyTorch's default (NCHW) path runs through its slow single-threaded
im2col kernel. Channels-last tensors go through oneDNN for every convolution, and folding each
eval-mode BatchNorm into its convolution (w' = w * g / sqrt(v + eps), b' = (b - m) * g / sqrt(v + eps)
+ beta) removes 49 ops per tower. Measured on the 2-core development box, 6-channel B0 tower at
96x96, batch 1: 28.7 ms -> see `benchmarks/edge_inference.py` for the step figures.

The copies compute the same function up to float rounding (~1e-6 relative). `FoldedCopy` rebuilds
its copy when a source weight or BatchNorm statistic changes (tensor version counters), so training
between two inference calls never serves stale weights.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from lerobot_omnivla.policy.edge.weight_versions import state_versions

# (convolution, BatchNorm right after it) attribute pairs, per module: timm's EfficientNet stem and head,
# its DepthwiseSeparableConv and InvertedResidual blocks, and our FiLM block (conv2 -> norm2).
_CONV_BN_PAIRS = (("conv_stem", "bn1"), ("conv_head", "bn2"), ("conv_dw", "bn1"), ("conv_pw", "bn2"),
                  ("conv_pw", "bn1"), ("conv_dw", "bn2"), ("conv_pwl", "bn3"), ("conv2", "norm2"))


def _activation_after(bn: nn.BatchNorm2d) -> nn.Module:
    """What a (timm BatchNormAct2d) BatchNorm does after normalising: its dropout and activation."""
    parts = [m for m in (getattr(bn, "drop", None), getattr(bn, "act", None)) if m is not None]
    return nn.Sequential(*parts) if parts else nn.Identity()


@torch.no_grad()
def _fold(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> None:
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    bias = conv.bias if conv.bias is not None else torch.zeros_like(bn.running_mean)
    conv.weight.mul_(scale.view(-1, 1, 1, 1))
    conv.bias = nn.Parameter((bias - bn.running_mean) * scale + bn.bias)


def _pairs_of(module: nn.Module, pairs: tuple) -> list[tuple[str, str]]:
    """The (conv, bn) attribute pairs of one module whose order is conv -> bn (at most one per conv)."""
    found, convs, bns = [], set(), set()
    for conv_name, bn_name in pairs:
        conv, bn = getattr(module, conv_name, None), getattr(module, bn_name, None)
        if (isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d) and bn.track_running_stats
                and conv.out_channels == bn.num_features and conv_name not in convs and bn_name not in bns):
            found.append((conv_name, bn_name))
            convs.add(conv_name)
            bns.add(bn_name)
    return found


def folded_copy(module: nn.Module) -> nn.Module:
    """An eval-mode, channels-last copy of `module` with its conv -> BatchNorm pairs folded.

    The pairs are found by attribute name, in the order the block's forward runs them; timm's
    InvertedResidual is conv_pw -> bn1 -> conv_dw -> bn2 -> conv_pwl -> bn3, its
    DepthwiseSeparableConv conv_dw -> bn1 -> conv_pw -> bn2, so the per-class orders are resolved below.
    """
    copied = copy.deepcopy(module).eval()
    for sub in copied.modules():
        kind = type(sub).__name__
        if kind == "DepthwiseSeparableConv":
            pairs = (("conv_dw", "bn1"), ("conv_pw", "bn2"))
        elif kind == "InvertedResidual":
            pairs = (("conv_pw", "bn1"), ("conv_dw", "bn2"), ("conv_pwl", "bn3"))
        else:
            pairs = _CONV_BN_PAIRS
        for conv_name, bn_name in _pairs_of(sub, pairs):
            bn = getattr(sub, bn_name)
            _fold(getattr(sub, conv_name), bn)
            setattr(sub, bn_name, _activation_after(bn))
    return copied.to(memory_format=torch.channels_last)


class FoldedCopy:
    """`folded_copy(source)`, rebuilt whenever one of `source`'s parameters or buffers changes."""

    def __init__(self, source: nn.Module):
        self.source = source
        self._copy: nn.Module | None = None
        self._versions: tuple | None = None

    def __getstate__(self) -> dict:
        # A copy (deepcopy, pickle) rebuilds its folded module on first use instead of carrying it.
        return {**self.__dict__, "_copy": None, "_versions": None}

    def get(self) -> nn.Module:
        versions = state_versions(self.source)
        if self._copy is None or versions != self._versions:
            self._copy, self._versions = folded_copy(self.source), versions
        return self._copy

    def __call__(self, *args, **kwargs):
        args = [a.contiguous(memory_format=torch.channels_last) if isinstance(a, torch.Tensor) and a.ndim == 4 else a
                for a in args]
        return self.get()(*args, **kwargs)
