"""Cross-attention heads shared by the anchors: learned queries read a token memory.

The paper calls g_depth a "lightweight cross-attention head" and g_3D a "cross-attention decoder". Here each
block is pre-norm cross-attention to the memory plus an MLP; the queries do not attend to each other (our
choice: every query is answered from the memory alone, so a head's cost grows linearly with its query count,
256 templates per view at paper size, and it stays small next to the policy).
"""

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


class CrossAttentionBlock(nn.Module):
    def __init__(self, width: int, num_heads: int):
        super().__init__()
        self.query_norm = nn.LayerNorm(width)
        self.attention = nn.MultiheadAttention(width, num_heads, dropout=0.0, batch_first=True)
        self.mlp_norm = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width))

    def forward(self, queries: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        h = queries + self.attention(self.query_norm(queries), memory, memory, need_weights=False)[0]
        return h + self.mlp(self.mlp_norm(h))


class QueryDecoder(nn.Module):
    """`depth` cross-attention blocks and a final LayerNorm: (B, Q, W) queries x (B, M, W) memory -> (B, Q, W)."""

    def __init__(self, width: int, num_heads: int, depth: int):
        super().__init__()
        self.blocks = nn.ModuleList(CrossAttentionBlock(width, num_heads) for _ in range(depth))
        self.norm = nn.LayerNorm(width)

    def forward(self, queries: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        if queries.shape[0] != memory.shape[0]:  # batch-independent queries (a learned bank)
            queries = queries.expand(memory.shape[0], -1, -1)
        for block in self.blocks:
            queries = block(queries, memory)
        return self.norm(queries)


class MemoryProjection(nn.Sequential):
    """VLM-width tokens -> head width; the LayerNorm evens out the VLM's hidden-state scale."""

    def __init__(self, in_width: int, width: int):
        super().__init__(nn.LayerNorm(in_width), nn.Linear(in_width, width))
