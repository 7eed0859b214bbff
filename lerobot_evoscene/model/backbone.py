"""VLM backbone adapter for the Qwen2.5-VL family (transformers' own modules, composed not copied).

The adapter embeds images per view and language tokens, runs the text model over an arbitrary prefix with
a custom 4D mask, and returns the final hidden states plus the per-layer K/V cache for the action expert.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
import torch.utils.checkpoint
from torch import nn
from transformers import DynamicCache, Qwen2_5_VLConfig, Qwen2_5_VLModel
from transformers.image_utils import OPENAI_CLIP_MEAN, OPENAI_CLIP_STD

from lerobot_evoscene.configuration_evoscene import EvoSceneConfig, EvoSceneConfigError

logger = logging.getLogger(__name__)


# Qwen2.5-VL-3B-Instruct's sizes as config fields (the `scratch` group): the paper's architecture with random
# weights (no download), for memory and latency measurements and weight-free shape checks.
QWEN2_5_VL_3B_SIZES = dict(
    pretrained_backbone_path=None,
    scratch=dict(vlm_hidden_size=2048, vlm_num_layers=36, vlm_num_heads=16, vlm_num_kv_heads=2,
                 vlm_intermediate_size=11008, vlm_vocab_size=151936, vlm_rms_norm_eps=1e-6,
                 vision_depth=32, vision_hidden_size=1280, vision_num_heads=16, vision_intermediate_size=3420),
)


@dataclass(frozen=True)
class BackboneDims:
    hidden_size: int
    num_layers: int
    num_heads: int
    num_kv_heads: int
    head_dim: int
    rope_theta: float
    rms_norm_eps: float


def tiny_qwen2_5_vl_config(cfg: EvoSceneConfig) -> Qwen2_5_VLConfig:
    """A random-init Qwen2.5-VL sized by the config's vlm_*/vision_* fields."""
    text = dict(
        hidden_size=cfg.scratch.vlm_hidden_size,
        num_hidden_layers=cfg.scratch.vlm_num_layers,
        num_attention_heads=cfg.scratch.vlm_num_heads,
        num_key_value_heads=cfg.scratch.vlm_num_kv_heads,
        intermediate_size=cfg.scratch.vlm_intermediate_size,
        vocab_size=cfg.scratch.vlm_vocab_size,
        rms_norm_eps=cfg.scratch.vlm_rms_norm_eps,
        max_position_embeddings=4096,
        rope_parameters={"rope_type": "default", "rope_theta": cfg.rope_theta or 10000.0,
                         "mrope_section": _mrope_section(cfg)},
        pad_token_id=0,
    )
    vision = dict(
        depth=cfg.scratch.vision_depth,
        hidden_size=cfg.scratch.vision_hidden_size,
        num_heads=cfg.scratch.vision_num_heads,
        intermediate_size=cfg.scratch.vision_intermediate_size,
        out_hidden_size=cfg.scratch.vlm_hidden_size,
        fullatt_block_indexes=[cfg.scratch.vision_depth - 1],
        window_size=112,
        patch_size=14,
        spatial_merge_size=2,
        temporal_patch_size=2,
    )
    config = Qwen2_5_VLConfig(text_config=text, vision_config=vision)
    config._attn_implementation = "sdpa"
    config.text_config._attn_implementation = "sdpa"
    config.vision_config._attn_implementation = "sdpa"
    return config


def _mrope_section(cfg: EvoSceneConfig) -> list[int]:
    # M-RoPE splits the rotary half-dimension into (t, h, w) sections; the prefix uses one position per
    # token on all three axes, which makes M-RoPE equal to plain RoPE.
    half = cfg.scratch.vlm_hidden_size // cfg.scratch.vlm_num_heads // 2
    t = half // 4
    h = (half - t) // 2
    return [t, h, half - t - h]


class QwenVLBackbone(nn.Module):
    def __init__(self, cfg: EvoSceneConfig):
        super().__init__()
        if cfg.pretrained_backbone_path:
            self.vlm = self._load_pretrained(cfg.pretrained_backbone_path, cfg.rope_theta)
        else:
            self.vlm = Qwen2_5_VLModel(tiny_qwen2_5_vl_config(cfg))
        vis = self.vlm.config.vision_config
        self.patch_size = vis.patch_size
        self.merge_size = vis.spatial_merge_size
        self.temporal_patch_size = vis.temporal_patch_size
        self.image_size = cfg.image_size
        self.register_buffer("pixel_mean", torch.tensor(OPENAI_CLIP_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("pixel_std", torch.tensor(OPENAI_CLIP_STD).view(1, 3, 1, 1), persistent=False)
        if cfg.freeze_vision_encoder:
            self.vlm.visual.requires_grad_(False)
        if cfg.gradient_checkpointing:
            # The vision tower keeps no cache, so transformers' own per-block checkpointing serves (in training
            # only); the language layers are checkpointed in _checkpointed_prefix, which keeps their KV.
            self.vlm.visual.gradient_checkpointing_enable({"use_reentrant": False})

    @staticmethod
    def _load_pretrained(path: str, rope_theta: float = 0.0) -> Qwen2_5_VLModel:
        from transformers import AutoConfig, Qwen2_5_VLForConditionalGeneration

        local = Path(path).expanduser()
        source = str(local) if local.exists() else path
        try:
            kwargs = {}
            if rope_theta:  # the rotary tables are built from the config at construction, so set it before
                config = AutoConfig.from_pretrained(source)
                config.text_config.rope_parameters["rope_theta"] = float(rope_theta)
                kwargs["config"] = config
            full = Qwen2_5_VLForConditionalGeneration.from_pretrained(
                source, torch_dtype=torch.float32, attn_implementation="sdpa", **kwargs
            )
        except OSError as e:
            raise EvoSceneConfigError(
                f"Could not load the pretrained backbone from `pretrained_backbone_path`={path!r}: {e}. "
                "Give a local folder with config.json and safetensors weights (e.g. a download of "
                "Qwen/Qwen2.5-VL-3B-Instruct), or leave it unset for a random-init backbone."
            ) from e
        logger.info("Loaded pretrained Qwen2.5-VL backbone from %s", source)
        return full.model  # the LM head is not used by a policy

    @property
    def dims(self) -> BackboneDims:
        t = self.vlm.config.text_config
        head_dim = getattr(t, "head_dim", None) or t.hidden_size // t.num_attention_heads
        return BackboneDims(
            hidden_size=t.hidden_size,
            num_layers=t.num_hidden_layers,
            num_heads=t.num_attention_heads,
            num_kv_heads=t.num_key_value_heads,
            head_dim=head_dim,
            rope_theta=float(t.rope_parameters["rope_theta"]),
            rms_norm_eps=t.rms_norm_eps,
        )

    @property
    def tokens_per_image(self) -> int:
        return (self.image_size // (self.patch_size * self.merge_size)) ** 2

    def _patchify(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3, S, S) in [0, 1] -> flattened patches and grid_thw, as Qwen2-VL's image processor lays them out."""
        n = images.shape[0]
        x = F.interpolate(images, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False)
        x = (x - self.pixel_mean.to(x.dtype)) / self.pixel_std.to(x.dtype)
        x = x.unsqueeze(1).expand(-1, self.temporal_patch_size, -1, -1, -1)  # a still image fills both time slots
        p, m = self.patch_size, self.merge_size
        g = self.image_size // p
        x = x.reshape(n, 1, self.temporal_patch_size, 3, g // m, m, p, g // m, m, p)
        x = x.permute(0, 1, 4, 7, 5, 8, 3, 2, 6, 9)
        x = x.reshape(n * g * g, 3 * self.temporal_patch_size * p * p)
        grid = torch.tensor([[1, g, g]] * n, device=images.device)
        return x, grid

    def embed_images(self, images: list[torch.Tensor]) -> list[torch.Tensor]:
        """Per-view (B, 3, H, W) -> per-view (B, tokens_per_image, D) merged vision tokens."""
        b = images[0].shape[0]
        stacked = torch.cat(images, dim=0)  # view-major
        pixels, grid = self._patchify(stacked.to(self.vlm.visual.dtype))
        merged = self.vlm.visual(pixels, grid_thw=grid).pooler_output
        merged = merged.view(len(images), b, self.tokens_per_image, -1)
        return list(merged.unbind(0))

    def embed_language(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.vlm.language_model.embed_tokens(tokens)

    @property
    def embedding_std(self) -> float:
        weight = self.vlm.language_model.embed_tokens.weight
        if weight.is_meta:  # shape-only construction: use the init scale
            return float(self.vlm.config.text_config.initializer_range)
        return float(weight.detach().float().std())

    def forward_prefix(
        self, embeds: torch.Tensor, mask: torch.Tensor, position_ids: torch.Tensor, checkpoint: bool = False
    ) -> tuple[torch.Tensor, list[tuple[torch.Tensor, torch.Tensor]]]:
        """Run the text model over the prefix; returns final hidden states and per-layer (K, V).

        `mask` is the (B, 1, L, L) additive float mask; passing it under the layer-type key skips
        transformers' own causal-mask construction. `checkpoint`: each decoder layer is recomputed in the
        backward pass (gradient checkpointing).
        """
        lm = self.vlm.language_model
        if checkpoint and torch.is_grad_enabled():
            return self._checkpointed_prefix(embeds, mask.to(embeds.dtype), position_ids)
        out = lm(
            inputs_embeds=embeds,
            attention_mask={"full_attention": mask.to(embeds.dtype)},
            position_ids=position_ids,
            use_cache=True,
        )
        cache = out.past_key_values
        kv = [(layer.keys, layer.values) for layer in cache.layers]
        return out.last_hidden_state, kv

    def _checkpointed_prefix(self, embeds, mask, position_ids):
        # The loop of Qwen2_5_VLTextModel.forward over its own modules, one checkpoint per decoder layer.
        # transformers' gradient checkpointing drops the KV cache, which the action expert attends to, so each
        # layer here fills a cache of its own and returns its (K, V): a recomputation then repeats it exactly.
        lm = self.vlm.language_model
        if set(lm.config.layer_types) != {"full_attention"}:
            raise EvoSceneConfigError("gradient_checkpointing needs a backbone whose layers all use full attention.")
        positions = position_ids[None].expand(3, *position_ids.shape)  # M-RoPE's (t, h, w) axes, all equal
        rotary = lm.rotary_emb(embeds, positions)
        hidden, kv = embeds, []
        for layer in lm.layers:
            hidden, k, v = torch.utils.checkpoint.checkpoint(_layer_with_kv, layer, hidden, mask, rotary,
                                                             use_reentrant=False)
            kv.append((k, v))
        return lm.norm(hidden), kv


def _layer_with_kv(layer: nn.Module, hidden: torch.Tensor, mask: torch.Tensor, rotary):
    cache = DynamicCache()
    out = layer(hidden, attention_mask=mask, position_embeddings=rotary, position_ids=None, past_key_values=cache,
                use_cache=True)
    own = cache.layers[layer.self_attn.layer_idx]
    return out, own.keys, own.values
