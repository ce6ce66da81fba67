"""The edge transformer for batch-1 CPU inference, with its linear weights packed once for oneDNN.

At batch 1 the transformer sees ~7 tokens, so each of its linears is a (7 x 1024) x (1024 x 4096)
product: memory-bound on its weights (~50 M parameters, 200 MB per step in the released model).
PyTorch's default CPU GEMM then runs on a single thread and reads the (out, in) weights across their
stride; oneDNN with weights reordered once into its blocked layout ran the same product about 2x
faster on the 2-core development box (1024 -> 4096 linear at 8 rows: 4.9 ms -> 2.1-2.9 ms), with the
bias and GELU fused into the call. Same arithmetic in float32: outputs agree with
`nn.TransformerEncoder` to float rounding (~1e-6).

`PackedTransformer.run` is the pre-norm `nn.TransformerEncoderLayer` stack of `OmniVLAEdge` without a
padding mask (the streaming step feeds only the tokens a modality uses). Packs are rebuilt when a
weight changes (tracked by the tensors' version counters), so an optimizer step between two
inference calls is never served stale weights. Where oneDNN is unavailable (or not on CPU), plain
`F.linear` is used.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lerobot_omnivla.policy.edge.weight_versions import state_versions


def _onednn_usable(weight: torch.Tensor) -> bool:
    return (weight.device.type == "cpu" and weight.dtype == torch.float32 and torch.backends.mkldnn.is_available()
            and hasattr(torch.ops.mkldnn, "_linear_pointwise") and hasattr(torch.ops.mkldnn, "_reorder_linear_weight"))


class _PackedLinear:
    """y = activation(x @ W^T + b) for 2-D x, with W reordered for oneDNN (or plain F.linear)."""

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, rows: int):
        self.bias = bias.detach()
        self.onednn = _onednn_usable(weight)
        self.weight = (torch.ops.mkldnn._reorder_linear_weight(weight.detach(), rows) if self.onednn
                       else weight.detach())

    def __call__(self, x: torch.Tensor, activation: str = "none") -> torch.Tensor:
        if self.onednn:
            scalars = [None] if activation == "relu" else []
            algorithm = "none" if activation == "gelu" else ""
            return torch.ops.mkldnn._linear_pointwise(x, self.weight, self.bias, activation, scalars, algorithm)
        y = F.linear(x, self.weight, self.bias)
        return F.gelu(y) if activation == "gelu" else y


class PackedTransformer:
    """Inference-only pre-norm transformer stack over one sequence (1, L, d), weights packed once."""

    def __init__(self, encoder: nn.TransformerEncoder):
        for layer in encoder.layers:
            if not (layer.norm_first and layer.self_attn.batch_first and layer.activation_relu_or_gelu == 2):
                raise ValueError("PackedTransformer expects pre-norm, batch-first GELU layers (OmniVLAEdge's)")
        if encoder.norm is not None:
            raise ValueError("PackedTransformer expects no final norm (OmniVLAEdge has none)")
        self.encoder = encoder
        self._packed: list[dict] | None = None
        self._versions: tuple | None = None
        self._rows = 0

    def __getstate__(self) -> dict:
        # oneDNN-packed tensors cannot be pickled or deep-copied: a copy repacks on its first call.
        return {**self.__dict__, "_packed": None, "_versions": None}

    def _pack(self, rows: int) -> None:
        versions = state_versions(self.encoder)
        if self._packed is not None and versions == self._versions and rows == self._rows:
            return
        self._packed = [
            {"qkv": _PackedLinear(layer.self_attn.in_proj_weight, layer.self_attn.in_proj_bias, rows),
             "out": _PackedLinear(layer.self_attn.out_proj.weight, layer.self_attn.out_proj.bias, rows),
             "ff1": _PackedLinear(layer.linear1.weight, layer.linear1.bias, rows),
             "ff2": _PackedLinear(layer.linear2.weight, layer.linear2.bias, rows),
             "norm1": layer.norm1, "norm2": layer.norm2, "heads": layer.self_attn.num_heads}
            for layer in self.encoder.layers]
        self._versions, self._rows = versions, rows

    @torch.inference_mode()
    def run(self, tokens: torch.Tensor) -> torch.Tensor:
        """(1, L, d) -> (1, L, d), as `encoder(tokens)` in eval mode."""
        if tokens.shape[0] != 1:
            raise ValueError(f"PackedTransformer runs one sequence; got a batch of {tokens.shape[0]}")
        length, dim = tokens.shape[1:]
        self._pack(length)
        x = tokens[0]
        for layer in self._packed:
            heads = layer["heads"]
            h = F.layer_norm(x, (dim,), layer["norm1"].weight, layer["norm1"].bias, layer["norm1"].eps)
            q, k, v = layer["qkv"](h).view(length, 3, heads, dim // heads).permute(1, 2, 0, 3)
            attended = F.scaled_dot_product_attention(q, k, v)  # (heads, L, d/heads)
            x = x + layer["out"](attended.transpose(0, 1).reshape(length, dim))
            h = F.layer_norm(x, (dim,), layer["norm2"].weight, layer["norm2"].bias, layer["norm2"].eps)
            x = x + layer["ff2"](layer["ff1"](h, "gelu"))
        return x.unsqueeze(0)
