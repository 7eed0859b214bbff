"""Action expert: a time-conditioned transformer that reads the VLM prefix cache layer by layer.

Each expert layer has its own norms, projections and MLP (Qwen2 modules from transformers); its keys and
values are appended to the cached prefix K/V of one VLM layer, so the expert shares the VLM's head_dim and
KV-head count. The cache itself is only read, never written: the Euler loop reuses it unchanged.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
import torch.utils.checkpoint
from torch import nn
from transformers import Qwen2Config
from transformers.models.qwen2.modeling_qwen2 import (
    Qwen2MLP,
    Qwen2RMSNorm,
    Qwen2RotaryEmbedding,
    apply_rotary_pos_emb,
)


def sinusoidal_time_embedding(tau: torch.Tensor, dim: int, min_period: float, max_period: float) -> torch.Tensor:
    """(B,) flow time in [0, 1] -> (B, dim) sine/cosine features over log-spaced periods."""
    fraction = torch.linspace(0.0, 1.0, dim // 2, dtype=torch.float64, device=tau.device)
    period = min_period * (max_period / min_period) ** fraction
    angle = tau.double()[:, None] * (2 * math.pi / period)[None]
    return torch.cat([angle.sin(), angle.cos()], dim=-1).float()


def time_conditioning_mlp(kind: str, width: int) -> nn.Module | None:
    """What turns the sine-cosine flow-time features into the AdaRMS condition (None: the features themselves).

    "mlp" is EvoScene's own; "sinusoidal" and "mlp_silu" are LingBot-VLA's two forms (`embed_suffix` in
    lingbotvla/models/vla/pi0/modeling_lingbot_vla.py, without and with `separate_time_proj`), so that its
    AdaRMS weights see the condition they were trained on.
    """
    if kind == "sinusoidal":
        return None
    layers = [nn.Linear(width, width), nn.SiLU(), nn.Linear(width, width)]
    if kind == "mlp_silu":
        layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class AdaRMSNorm(nn.Module):
    """RMSNorm whose scale, shift and residual gate are set by the flow time (zero-init: a plain pre-norm)."""

    def __init__(self, width: int, eps: float):
        super().__init__()
        self.norm = Qwen2RMSNorm(width, eps=eps)
        self.modulation = nn.Linear(width, 3 * width)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        scale, shift, gate = self.modulation(cond)[:, None].chunk(3, dim=-1)
        return self.norm(x) * (1 + scale) + shift, 1 + gate


class ExpertLayer(nn.Module):
    def __init__(self, config: Qwen2Config):
        super().__init__()
        w, hd = config.hidden_size, config.head_dim
        self.num_heads, self.num_kv_heads, self.head_dim = config.num_attention_heads, config.num_key_value_heads, hd
        self.attn_norm = AdaRMSNorm(w, config.rms_norm_eps)
        self.q_proj = nn.Linear(w, self.num_heads * hd, bias=True)
        self.k_proj = nn.Linear(w, self.num_kv_heads * hd, bias=True)
        self.v_proj = nn.Linear(w, self.num_kv_heads * hd, bias=True)
        self.o_proj = nn.Linear(self.num_heads * hd, w, bias=False)
        self.mlp_norm = AdaRMSNorm(w, config.rms_norm_eps)
        self.mlp = Qwen2MLP(config)

    def forward(self, h, cond, cos, sin, prefix_k, prefix_v, mask):
        b, n, _ = h.shape
        x, gate = self.attn_norm(h, cond)
        q = self.q_proj(x).view(b, n, self.num_heads, self.head_dim).transpose(1, 2)
        k = self.k_proj(x).view(b, n, self.num_kv_heads, self.head_dim).transpose(1, 2)
        v = self.v_proj(x).view(b, n, self.num_kv_heads, self.head_dim).transpose(1, 2)
        q, k = apply_rotary_pos_emb(q, k, cos, sin)
        k = torch.cat([prefix_k.to(k.dtype), k], dim=2)
        v = torch.cat([prefix_v.to(v.dtype), v], dim=2)
        attn = F.scaled_dot_product_attention(q, k, v, attn_mask=mask[:, None], enable_gqa=True)
        h = h + gate * self.o_proj(attn.transpose(1, 2).reshape(b, n, -1))
        x, gate = self.mlp_norm(h, cond)
        return h + gate * self.mlp(x)


class ActionExpert(nn.Module):
    def __init__(self, width: int, depth: int, num_heads: int, num_kv_heads: int, head_dim: int,
                 intermediate_size: int, rope_theta: float, rms_norm_eps: float,
                 min_period: float, max_period: float, time_conditioning: str = "mlp"):
        super().__init__()
        self.config = Qwen2Config(
            hidden_size=width,
            intermediate_size=intermediate_size,
            num_hidden_layers=depth,
            num_attention_heads=num_heads,
            num_key_value_heads=num_kv_heads,
            head_dim=head_dim,
            rms_norm_eps=rms_norm_eps,
            rope_parameters={"rope_type": "default", "rope_theta": rope_theta},
            hidden_act="silu",
        )
        self.min_period, self.max_period = min_period, max_period
        self.layers = nn.ModuleList([ExpertLayer(self.config) for _ in range(depth)])
        self.final_norm = AdaRMSNorm(width, rms_norm_eps)
        self.rotary = Qwen2RotaryEmbedding(self.config)
        self.time_mlp = time_conditioning_mlp(time_conditioning, width)

    @property
    def width(self) -> int:
        return self.config.hidden_size

    def forward(self, suffix: torch.Tensor, tau: torch.Tensor, prefix_kv: list[tuple[torch.Tensor, torch.Tensor]],
                mask: torch.Tensor, position_ids: torch.Tensor, checkpoint: bool = False) -> torch.Tensor:
        """suffix (B, Ls, W); tau (B,); prefix_kv: one (K, V) per expert layer; mask (B, Ls, Lp+Ls) bool.
        `checkpoint`: each layer is recomputed in the backward pass (gradient checkpointing)."""
        cond = sinusoidal_time_embedding(tau, self.width, self.min_period, self.max_period)
        if self.time_mlp is not None:
            cond = self.time_mlp(cond)
        cos, sin = self.rotary(suffix, position_ids)
        h = suffix
        checkpoint = checkpoint and torch.is_grad_enabled()
        for layer, (k, v) in zip(self.layers, prefix_kv, strict=True):
            if checkpoint:
                h = torch.utils.checkpoint.checkpoint(layer, h, cond, cos, sin, k, v, mask, use_reentrant=False)
            else:
                h = layer(h, cond, cos, sin, k, v, mask)
        return self.final_norm(h, cond)[0]
