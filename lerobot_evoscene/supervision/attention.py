"""Query decoder shared by the anchors' heads: learned queries cross-attend to a token memory."""

from __future__ import annotations

import torch
from torch import nn


def head_width(config, hidden_size: int) -> int:
    """Width of the training-only heads: `aux_width`, or half the VLM width (light next to the VLM)."""
    width = config.aux_width or hidden_size // 2
    if width % config.aux_num_heads:
        raise ValueError(f"The head width {width} (`aux_width`={config.aux_width}) is not divisible by "
                         f"`aux_num_heads`={config.aux_num_heads}; set --policy.aux_width explicitly.")
    return width


class QueryDecoder(nn.Module):
    """Pre-norm transformer decoder (query self-attention, cross-attention to memory, MLP), no dropout."""

    def __init__(self, width: int, num_heads: int, depth: int):
        super().__init__()
        layer = nn.TransformerDecoderLayer(width, num_heads, dim_feedforward=4 * width, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.layers = nn.TransformerDecoder(layer, depth)
        self.norm = nn.LayerNorm(width)

    def forward(self, queries: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """queries (B, Q, W), memory (B, M, W) -> (B, Q, W)."""
        return self.norm(self.layers(queries, memory))


class MemoryProjection(nn.Sequential):
    """VLM-width tokens -> head width; the LayerNorm evens out the VLM's hidden-state scale."""

    def __init__(self, in_width: int, width: int):
        super().__init__(nn.LayerNorm(in_width), nn.Linear(in_width, width))
