"""Scene Predictor (`pred`): future scene latents ŝ_{t+k_1..k_K}, the targets of the scene flow matching.

A causal transformer over [r_t, s_p, a_t..a_{t+H}, q_1..q_K] (mask in `predictor_mask`); q_i starts from s_p
plus a learned key-frame embedding and returns ŝ_{t+k_i} = s_p + Δ_i (N_prior x D). `prepare` hands ŝ to the
policy, which standardizes and detaches it as z_0; L_pred decodes ŝ with the global anchor's (g_3D, W_proj)
and matches the 3D teacher's features of frame t + k_i (clamped to the episode's last frame).
"""

from __future__ import annotations

import torch
from torch import nn

from lerobot_evoscene.supervision.attention import MemoryProjection, head_width
from lerobot_evoscene.supervision.geometric_anchor import (
    FUTURE_SCENES_KEY,
    QUERY_INIT_STD,
    build_scene_decoder,
    decode_scenes,
    layer_norm_l1,
)
from lerobot_evoscene.supervision.hooks import LossContext, ModelDims, register_loss_hook
from lerobot_evoscene.model.key_frame_offsets import OffsetEmbedding
from lerobot_evoscene.supervision.predictor_mask import PredictorLayout, sampled_predictor_mask, scene_predictor_mask
from lerobot_evoscene.supervision.targets import TeacherTargetHook

GLOBAL_ANCHOR_HOOK = "rep"
PREDICTION_KEY = "pred.scene"  # ŝ in ctx.extras, so L_pred reads its own prediction


class ScenePredictor(nn.Module):
    def __init__(self, hidden_size: int, state_dim: int, action_dim: int, layout: PredictorLayout, width: int,
                 num_heads: int, depth: int, sampled_offsets: bool = False):
        super().__init__()
        self.layout = layout
        self.num_heads = num_heads
        # Sampled key frames: the query of a key frame also carries its offset (see model/key_frame_offsets.py).
        self.offset_embed = OffsetEmbedding(layout.chunk, width) if sampled_offsets else None
        self.state_in = nn.Linear(state_dim, width)
        self.scene_in = MemoryProjection(hidden_size, width)
        self.action_in = nn.Linear(action_dim, width)
        self.action_pos = nn.Parameter(torch.randn(layout.chunk, width) * QUERY_INIT_STD)
        self.key_frame = nn.Parameter(torch.randn(len(layout.offsets), width) * QUERY_INIT_STD)
        layer = nn.TransformerEncoderLayer(width, num_heads, dim_feedforward=4 * width, dropout=0.0,
                                           activation="gelu", batch_first=True, norm_first=True)
        self.transformer = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(width)
        self.out = nn.Linear(width, hidden_size)
        self.register_buffer("blocked", ~scene_predictor_mask(layout), persistent=False)

    def forward(self, state: torch.Tensor, s_p: torch.Tensor, actions: torch.Tensor,
                action_is_pad: torch.Tensor | None = None, offsets: torch.Tensor | None = None) -> torch.Tensor:
        """(B, S), (B, N, D), (B, chunk, A), (B, chunk), sampled (B, K) offsets -> ŝ (B, K, N, D)."""
        b, n, _ = s_p.shape
        k = len(self.layout.offsets)
        s_p = s_p.float()
        scene = self.scene_in(s_p)
        queries = scene[:, None] + self.key_frame[None, :, None]  # q_i initialised from s_p
        blocked = self.blocked
        if self.offset_embed is not None:
            if offsets is None:
                raise ValueError("This Scene Predictor was built for sampled key frames: pass each row's offsets.")
            queries = queries + self.offset_embed(offsets)[:, :, None]
            # nn.MultiheadAttention takes a per-row mask as (B * heads, L, L).
            blocked = (~sampled_predictor_mask(self.layout, offsets)).repeat_interleave(self.num_heads, dim=0)
        tokens = torch.cat([self.state_in(state.float())[:, None], scene,
                            self.action_in(actions.float()) + self.action_pos, queries.flatten(1, 2)], dim=1)
        padding = torch.zeros(b, tokens.shape[1], dtype=torch.bool, device=tokens.device)
        if action_is_pad is not None:
            padding[:, self.layout.actions] = action_is_pad.bool()  # actions past the episode end
        h = self.transformer(tokens, mask=blocked, src_key_padding_mask=padding)
        delta = self.out(self.norm(h[:, self.layout.query(0).start :])).reshape(b, k, n, -1)
        return s_p[:, None] + delta


@register_loss_hook("pred")
class ScenePredictorHook(TeacherTargetHook):
    def __init__(self, config, dims: ModelDims):
        super().__init__(config.lambda_pred, config)
        self.offsets = list(config.key_frame_offsets)
        self.layer_norm = config.pred_layer_norm
        layout = PredictorLayout(config.n_prior_slots, config.chunk_size, tuple(self.offsets))
        self.predictor = ScenePredictor(dims.hidden_size, dims.state_dim, dims.action_dim, layout,
                                        head_width(config, dims.hidden_size), config.aux_num_heads,
                                        config.predictor_depth, config.key_frame_sampling == "sampled")
        # (g_3D, W_proj) exist once: the global anchor's when it trains too, else this hook's own.
        self.own_decoder = (None if GLOBAL_ANCHOR_HOOK in config.loss_hooks
                            else build_scene_decoder(self, config, dims))

    def prepare(self, ctx: LossContext) -> None:
        s_hat = self.predictor(ctx.state, ctx.s_p, ctx.actions, ctx.action_is_pad, ctx.key_frame_offsets)
        ctx.extras[PREDICTION_KEY] = s_hat
        ctx.scene_prediction = s_hat
        if self.own_decoder is None:
            ctx.extras[FUTURE_SCENES_KEY] = s_hat  # decoded in the global anchor's g_3D pass

    def decoded_prediction(self, ctx: LossContext) -> torch.Tensor:
        """P̃_{t+k_i} = W_proj · g_3D(ŝ_{t+k_i}): (B, K, V, T, C)."""
        if self.own_decoder is None:
            return decode_scenes(ctx, ctx.hooks[GLOBAL_ANCHOR_HOOK].decoder)[1]
        s_hat = ctx.extras[PREDICTION_KEY]
        return self.own_decoder(s_hat.flatten(0, 1)).unflatten(0, s_hat.shape[:2])

    def forward(self, ctx: LossContext) -> torch.Tensor:
        offsets = self.offsets if ctx.key_frame_offsets is None else ctx.key_frame_offsets
        target = self.teacher_targets(ctx, "scene", offsets)  # (B, K, V, T, C)
        return layer_norm_l1(self.decoded_prediction(ctx), target, self.layer_norm)
