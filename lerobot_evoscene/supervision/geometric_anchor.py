"""Geometric Anchor: the two training-only heads that ground the scene slots in geometry.

- Global 3D anchor (`rep`): view-conditioned queries q_dec cross-attend to the scene representation s_p
  (g_3D), a linear W_proj maps them into the 3D teacher's feature space, and
  L_rep = mean_v |LN(P_t^v) - LN(Z_t^v)|_1. The same `SceneDecoder` decodes the Scene Predictor's future
  scenes for L_pred.
- Local depth anchor (`geo`): for each view i, view i's VLM image-token outputs are replaced by a learned mask
  embedding m; template queries q_tmpl cross-attend to [image tokens of all views (i masked), s_obs^(i), s_p]
  (g_depth) and regress view i's depth-teacher features; L_geo = mean_i SmoothL1(f̂_i, f_i).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lerobot_evoscene.model.scene_prefix import standardize
from lerobot_evoscene.supervision.attention import MemoryProjection, QueryDecoder, head_width
from lerobot_evoscene.supervision.hooks import LossContext, ModelDims, register_loss_hook
from lerobot_evoscene.supervision.targets import TeacherTargetHook

QUERY_INIT_STD = 0.02
# Future scenes (B, K, N, D) that a hook (the Scene Predictor) hands to the shared g_3D pass in prepare().
FUTURE_SCENES_KEY = "g3d.future_scenes"
_DECODED_KEY = "g3d.decoded"


def layer_norm_l1(pred: torch.Tensor, target: torch.Tensor, layer_norm: bool = True) -> torch.Tensor:
    """Per-sample mean |LN(pred) - LN(target)| over every dim but the first (parameter-free per-token LN)."""
    if layer_norm:
        pred, target = standardize(pred), standardize(target)
    return (pred - target).abs().flatten(1).mean(dim=1)


class SceneDecoder(nn.Module):
    """g_3D and W_proj: (B, N, D) scene tokens -> (B, V, T, scene_dim) 3D-teacher-space features per view."""

    def __init__(self, hidden_size: int, num_views: int, tokens: int, width: int, num_heads: int, depth: int,
                 out_dim: int):
        super().__init__()
        self.queries = nn.Parameter(torch.randn(num_views, tokens, width) * QUERY_INIT_STD)  # q_dec, per view
        self.memory = MemoryProjection(hidden_size, width)
        self.decoder = QueryDecoder(width, num_heads, depth)
        self.proj = nn.Linear(width, out_dim)  # W_proj

    def forward(self, scene: torch.Tensor) -> torch.Tensor:
        b = scene.shape[0]
        v, t, w = self.queries.shape
        h = self.decoder(self.queries.reshape(1, v * t, w), self.memory(scene.float()))
        return self.proj(h).reshape(b, v, t, -1)


def build_scene_decoder(hook: TeacherTargetHook, config, dims: ModelDims) -> SceneDecoder:
    return SceneDecoder(dims.hidden_size, dims.num_views, hook.grid.scene_tokens,
                        head_width(config, dims.hidden_size), config.aux_num_heads, config.decoder_depth,
                        hook.scene_dim)


def decode_scenes(ctx: LossContext, decoder: SceneDecoder) -> tuple[torch.Tensor, torch.Tensor | None]:
    """(P_t (B, V, T, C), P̃ (B, K, V, T, C) or None): s_p and any future scenes in one g_3D pass, memoised.

    Every scene set is decoded independently, so one pass equals separate ones; it saves a decoder launch
    and a backward per step. The memo is redone if the decoder or the future scenes differ from its own."""
    future = ctx.extras.get(FUTURE_SCENES_KEY)
    memo = ctx.extras.get(_DECODED_KEY)
    if memo is None or memo[0] is not decoder or memo[1] is not future:
        b = ctx.s_p.shape[0]
        # fp32 throughout: s_p may come from a bf16 VLM while ŝ = s_p + Δ is fp32 (small Δ must survive).
        scenes = ctx.s_p.float() if future is None else torch.cat([ctx.s_p.float(), future.flatten(0, 1).float()])
        out = decoder(scenes)
        memo = (decoder, future, out[:b], None if future is None else out[b:].unflatten(0, future.shape[:2]))
        ctx.extras[_DECODED_KEY] = memo
    return memo[2], memo[3]


@register_loss_hook("rep")
class GlobalAnchorHook(TeacherTargetHook):
    """L_rep; owns the scene decoder (g_3D, W_proj) that the Scene Predictor's L_pred reuses."""

    def __init__(self, config, dims: ModelDims):
        super().__init__(config.lambda_rep, config)
        self.decoder = build_scene_decoder(self, config, dims)

    def forward(self, ctx: LossContext) -> torch.Tensor:
        pred, _ = decode_scenes(ctx, self.decoder)  # P_t: (B, V, T, C)
        return layer_norm_l1(pred, self.teacher_targets(ctx, "scene"))


class DepthDecoder(nn.Module):
    """g_depth with its template bank and mask embedding: per target view, masked cross-view depth features."""

    def __init__(self, hidden_size: int, num_views: int, tokens_per_image: int, n_obs: int, n_prior: int,
                 templates: int, width: int, num_heads: int, depth: int, out_dim: int):
        super().__init__()
        self.mask_embedding = nn.Parameter(torch.randn(hidden_size) * QUERY_INIT_STD)  # m
        self.templates = nn.Parameter(torch.randn(templates, width) * QUERY_INIT_STD)  # q_tmpl
        self.target_view = nn.Parameter(torch.randn(num_views, width) * QUERY_INIT_STD)  # which view to rebuild
        # Memory order [views' image tokens, s_obs^(i), s_p]: positions say which view and patch a token is.
        self.memory_pos = nn.Parameter(
            torch.randn(num_views * tokens_per_image + n_obs + n_prior, width) * QUERY_INIT_STD)
        self.memory = MemoryProjection(hidden_size, width)
        self.decoder = QueryDecoder(width, num_heads, depth)
        self.out = nn.Linear(width, out_dim)

    def forward(self, image_hidden: torch.Tensor, s_obs: torch.Tensor, s_p: torch.Tensor) -> torch.Tensor:
        """(B, V, T_img, D), (B, V, N_obs, D), (B, N_prior, D) -> (B, V, templates, out_dim), row i = view i."""
        b, v, t, _ = image_hidden.shape
        # The projection is per token, so project once and build the V masked memories at head width.
        images = self.memory(image_hidden.float())[:, None].expand(b, v, v, t, -1)  # [batch, target i, source j]
        masked = torch.eye(v, dtype=torch.bool, device=images.device)[None, :, :, None, None]
        images = torch.where(masked, self.memory(self.mask_embedding), images).reshape(b, v, v * t, -1)
        scene = self.memory(s_p.float())[:, None].expand(b, v, -1, -1)
        memory = torch.cat([images, self.memory(s_obs.float()), scene], dim=2) + self.memory_pos
        q = (self.templates[None] + self.target_view[:, None])[None].expand(b, -1, -1, -1).flatten(0, 1)
        return self.out(self.decoder(q, memory.flatten(0, 1))).reshape(b, v, self.templates.shape[0], -1)


@register_loss_hook("geo")
class LocalDepthAnchorHook(TeacherTargetHook):
    """L_geo: SmoothL1 between g_depth's masked-view predictions and the depth teacher's features."""

    def __init__(self, config, dims: ModelDims):
        super().__init__(config.lambda_geo, config)
        self.decoder = DepthDecoder(
            dims.hidden_size, dims.num_views, dims.tokens_per_image, config.n_obs_slots, config.n_prior_slots,
            self.grid.depth_tokens, head_width(config, dims.hidden_size), config.aux_num_heads,
            config.decoder_depth, self.depth_dim,
        )

    def forward(self, ctx: LossContext) -> torch.Tensor:
        pred = self.decoder(ctx.image_hidden, ctx.s_obs, ctx.s_p)
        target = self.teacher_targets(ctx, "depth")
        return F.smooth_l1_loss(pred, target, reduction="none").flatten(1).mean(dim=1)
