"""Initialise EvoScene-VLA from a LingBot-VLA checkpoint, the paper's starting point.

LingBot-VLA (github.com/Robbyant/lingbot-vla) is a pi0.5-style policy: a Qwen2.5-VL prefix and a Qwen2 action
expert of the same depth whose layer j attends to VLM layer j's keys and values, the layout EvoScene keeps. This
module maps its tensors onto ours, strictly: every LingBot-VLA tensor is loaded or deliberately dropped, every
EvoScene tensor is loaded or EvoScene's own (new), and anything else is an error that names it. Nothing is
written before the whole mapping has been checked against the tensor names and shapes of the files.

Checkpoint format, read from LingBot-VLA's sources (lingbotvla/models/module_utils.py): `save_model_weights`
writes transformers-style safetensors, `model.safetensors` or `model-0000i-of-0000n.safetensors` with
`model.safetensors.index.json`, in bf16; its post-training loader (`load_model_weights(post_training=True)`)
matches the names against `LingbotVlaPolicy.named_parameters()` and refuses any missing or extra one, so the
released checkpoints use exactly those names (`model.qwenvl_with_expert.qwen_expert.model.layers.0...`).
Assumption: the folder holds such safetensors files (a DCP training checkpoint must first be merged with
LingBot-VLA's scripts/mereg_dcp_to_hf.py). The architecture switches (adanorm_time, old_adanorm,
separate_time_proj, norm_qkv) come from LingBot-VLA's training YAML, not from the checkpoint's config.json, so the
form is read from the tensor names; no config file is needed.
"""

from __future__ import annotations

import json
import logging
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

import torch

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError

logger = logging.getLogger(__name__)

# Module prefixes of LingbotVlaPolicy's state dict (lingbotvla/models/vla/pi0/modeling_lingbot_vla.py:
# LingbotVlaPolicy.model = FlowMatching, .qwenvl_with_expert = QwenvlWithExpertModel with .qwenvl (a
# Qwen2_5_VLForConditionalGeneration from qwenvl_in_vla.py: .visual, .model) and .qwen_expert (Qwen2ForCausalLM)).
VLM = "model.qwenvl_with_expert.qwenvl."
EXPERT = "model.qwenvl_with_expert.qwen_expert.model."
HEADS = "model."

# LingBot-VLA rotates queries and keys of the prefix and the expert with `apply_rope` (lingbotvla/models/vla/pi0/
# utils.py), base 10000 whatever rope_theta the Qwen2.5-VL config holds.
LINGBOT_ROPE_THETA = 10_000.0
# Its expert's norms keep eps 1e-6 (qwen_expert_config, and the AdaRMSNorm classes' default); ours take the VLM's.
LINGBOT_EXPERT_EPS = 1e-6

# LingBot-VLA tensors left out on purpose: (prefix, why).
DROPPED = (
    (VLM + "lm_head.", "the VLM's text output head: a policy decodes no text"),
    (EXPERT.removesuffix("model.") + "lm_head.", "the expert's LM head, unused (LingBot-VLA deletes it)"),
    (EXPERT + "embed_tokens.", "the expert's token embedding, unused (LingBot-VLA deletes it)"),
    (HEADS + "depth_align_head.", "LingBot-VLA-Depth's training-only depth-alignment head"),
    (HEADS + "depth_align_embs", "LingBot-VLA-Depth's depth-alignment queries"),
)
# LingBot-VLA parts EvoScene has no counterpart for: loading around them would be half right. (key part, why).
REFUSED = (
    ("qwenvl_with_expert.expert_visual",
     "LingBot-VLA was trained with expert vision (enable_expert_vision: DINOv3 image tokens in the expert's "
     "suffix); EvoScene's suffix is [state | scene | actions] and has no such tokens"),
    ("q_layernorm.", "LingBot-VLA was trained with norm_qkv (a per-head RMSNorm on queries and keys); EvoScene's "
     "backbone and expert have no such norm"),
    ("k_layernorm.", "LingBot-VLA was trained with norm_qkv (a per-head RMSNorm on queries and keys); EvoScene's "
     "backbone and expert have no such norm"),
)
# EvoScene tensors with no LingBot-VLA counterpart: (prefix, what they are).
NEW = (
    ("model.scene_prefix.", "scene slots: observation slots, first-chunk prior, prior scale"),
    ("model.scene_token_embed", "scene-token embeddings (which key frame and slot)"),
    ("model.scene_in.", "scene-token input projection (VLM width -> expert width)"),
    ("model.scene_out.", "scene velocity head (expert width -> VLM width)"),
    ("model.keypoints.", "visual keypoint stem"),
    ("loss_hooks.", "training-only heads"),
)
TIME_MLP_NEW = ("model.expert.time_mlp.", "AdaRMS time MLP (LingBot-VLA's expert norms are plain, so unused at init)")

# AdaRMS forms of LingBot-VLA's expert norms (modeling_lingbot_vla.py), told apart by their tensor names.
PLAIN = "plain"  # Qwen2RMSNorm / FixQwen2RMSNorm: `weight` (adanorm_time off; the final norm of old_adanorm)
SCALE_SHIFT = "scale_shift"  # OldAdaRMSNorm, or AdaRMSNorm without gate: weight, gamma, beta
GATED = "gated"  # AdaRMSNorm with split_gate_liner: gamma, beta, gate (no weight)
FUSED = "fused"  # AdaRMSNorm with nosplit_gate_liner: gamma_beta_gate = [gamma | beta | gate] (no weight)
FORM_NAMES = {
    PLAIN: "plain RMSNorm",
    SCALE_SHIFT: "AdaRMS scale+shift (old_adanorm)",
    GATED: "AdaRMS scale+shift+gate (split_gate_liner)",
    FUSED: "AdaRMS scale+shift+gate in one Linear (nosplit_gate_liner)",
}


class LingbotCheckpointError(EvoSceneConfigError):
    """The LingBot-VLA checkpoint named by `pretrained_lingbot_path` does not fit the policy its config builds."""


# --- the folder ---------------------------------------------------------------------------------------------
def lingbot_checkpoint_files(path: str | Path) -> list[Path]:
    """The safetensors files of a LingBot-VLA checkpoint folder (the shards its index names, else every file)."""
    folder = Path(path).expanduser()
    field_ = f"`pretrained_lingbot_path`={str(path)!r}"
    if not folder.exists():
        raise EvoSceneConfigError(
            f"{field_} does not exist; give the local folder of a LingBot-VLA checkpoint (e.g. a download of "
            "robbyant/lingbot-vla-4b). Nothing is downloaded."
        )
    if not folder.is_dir():
        raise EvoSceneConfigError(f"{field_} is a file; give the folder that holds the checkpoint's safetensors.")
    index = folder / "model.safetensors.index.json"
    if index.is_file():
        try:
            weight_map = json.loads(index.read_text())["weight_map"]
        except (ValueError, KeyError) as e:
            raise EvoSceneConfigError(f"{index} is not a safetensors index (no readable `weight_map`): {e}.") from e
        files = [folder / name for name in sorted(set(weight_map.values()))]
        absent = [f.name for f in files if not f.is_file()]
        if absent:
            raise EvoSceneConfigError(f"{index.name} in {field_} names shards that are not there: {absent}.")
        return files
    if (folder / "model.safetensors").is_file():
        return [folder / "model.safetensors"]
    files = sorted(folder.glob("*.safetensors"))
    if not files:
        present = sorted(p.name for p in folder.iterdir())[:10]
        raise EvoSceneConfigError(
            f"{field_} holds no .safetensors file (found {present}). LingBot-VLA's training checkpoints "
            "(ckpt_manager: dcp) must first be merged into safetensors with its scripts/mereg_dcp_to_hf.py."
        )
    return files


class LingbotCheckpoint:
    """Tensor names and shapes of a LingBot-VLA checkpoint, read from the file headers; tensors on demand."""

    def __init__(self, files: list[Path]):
        from safetensors import safe_open

        self.files = files
        self.file_of: dict[str, Path] = {}
        self.shapes: dict[str, tuple[int, ...]] = {}
        for file in files:
            with safe_open(str(file), framework="pt") as f:
                for key in f.keys():
                    if key in self.file_of:
                        raise LingbotCheckpointError(
                            f"LingBot-VLA tensor `{key}` is in both {self.file_of[key].name} and {file.name}."
                        )
                    self.file_of[key] = file
                    self.shapes[key] = tuple(f.get_slice(key).get_shape())


# --- the mapping --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Part:
    """One block of an EvoScene tensor: a LingBot-VLA tensor (or one of its `chunks` equal row blocks), or a
    constant; `add` is added to it (our residual gate is 1 + g where LingBot-VLA's is g)."""

    source: str | None = None
    add: float = 0.0
    chunk: int = 0
    chunks: int = 1
    narrow_dim: int | None = None  # robot dims: a longer source may be cut to its leading entries here


@dataclass(frozen=True)
class Target:
    key: str  # EvoScene state-dict key
    parts: tuple[Part, ...]  # stacked along dim 0 in equal blocks
    fix: str  # the config field(s) that set this tensor's shape


@dataclass
class LingbotPlan:
    targets: list[Target]
    dropped: dict[str, str]  # LingBot-VLA key -> why
    new: dict[str, str]  # EvoScene key -> what it is
    forms: dict[str, str]  # what was read from the names: norm forms, time conditioning
    notes: list[str] = field(default_factory=list)
    narrowed: list[str] = field(default_factory=list)


@dataclass
class LingbotInitReport:
    path: str
    loaded: dict[str, tuple[str, ...]]  # EvoScene key -> the LingBot-VLA tensors it was built from
    dropped: dict[str, str]
    new: dict[str, str]
    forms: dict[str, str]
    notes: list[str]

    def summary(self) -> str:
        n_src = len({s for srcs in self.loaded.values() for s in srcs})
        lines = [f"LingBot-VLA init from {self.path}: {n_src} LingBot-VLA tensors loaded into {len(self.loaded)} "
                 "EvoScene tensors; " + "; ".join(f"{k}: {v}" for k, v in self.forms.items()) + "."]
        lines.append("  dropped LingBot-VLA tensors: " + (_grouped(self.dropped) or "none"))
        lines.append("  new EvoScene tensors (kept at their initialisation): " + (_grouped(self.new) or "none"))
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


def _grouped(keys: dict[str, str]) -> str:
    """`{key: why}` -> 'prefix* (n tensors): why; ...', one entry per reason."""
    groups: dict[str, list[str]] = {}
    for key, why in keys.items():
        groups.setdefault(why, []).append(key)
    out = []
    for why, ks in groups.items():
        prefix = _common_prefix(ks)
        out.append(f"{prefix}* ({len(ks)}): {why}" if len(ks) > 1 else f"{ks[0]}: {why}")
    return "; ".join(out)


def _common_prefix(keys: list[str]) -> str:
    parts = [k.split(".") for k in keys]
    common = []
    for level in zip(*parts):
        if len(set(level)) != 1:
            break
        common.append(level[0])
    return ".".join(common) + "." if common else ""


def _layer_count(keys, prefix: str) -> int:
    idx = {int(k[len(prefix):].split(".")[0]) for k in keys if k.startswith(prefix) and k[len(prefix)].isdigit()}
    return max(idx) + 1 if idx else 0


def _norm_form(keys, prefix: str) -> str | None:
    if prefix + "gamma_beta_gate.weight" in keys:
        return FUSED
    if prefix + "gate.weight" in keys:
        return GATED
    if prefix + "gamma.weight" in keys:
        return SCALE_SHIFT
    if prefix + "weight" in keys:
        return PLAIN
    return None


def _norm_targets(src: str, dst: str, form: str, fix: str) -> list[Target]:
    """LingBot-VLA norm `src` (any form) -> our AdaRMSNorm `dst` (norm.weight, modulation = [scale|shift|gate]).

    Ours: y = RMSNorm_w(x)·(1+scale) + shift, residual h + (1+gate)·f(y). LingBot-VLA's AdaRMS:
    y = (1+gamma)·x̂ (·w in the scale_shift form) + beta, residual h + gate·f(y) when gated, h + f(y) otherwise.
    So scale = gamma, shift = beta, our gate = LingBot's gate - 1 (bias offset), and a form without a gate or
    without conditioning maps to zero blocks: each form is reproduced exactly, nothing is approximated.
    """
    zero = Part(None, 0.0)
    if form == PLAIN:
        mod_w, mod_b = (zero, zero, zero), (zero, zero, zero)
    elif form == SCALE_SHIFT:
        mod_w = (Part(src + "gamma.weight"), Part(src + "beta.weight"), zero)
        mod_b = (Part(src + "gamma.bias"), Part(src + "beta.bias"), zero)
    elif form == GATED:
        mod_w = (Part(src + "gamma.weight"), Part(src + "beta.weight"), Part(src + "gate.weight"))
        mod_b = (Part(src + "gamma.bias"), Part(src + "beta.bias"), Part(src + "gate.bias", add=-1.0))
    else:  # FUSED: torch.chunk(gamma_beta_gate(cond), 3) gives gamma, beta, gate in that order
        w, b = src + "gamma_beta_gate.weight", src + "gamma_beta_gate.bias"
        mod_w = tuple(Part(w, chunk=i, chunks=3) for i in range(3))
        mod_b = (Part(b, chunk=0, chunks=3), Part(b, chunk=1, chunks=3), Part(b, add=-1.0, chunk=2, chunks=3))
    weight = Part(src + "weight") if form in (PLAIN, SCALE_SHIFT) else Part(None, 1.0)  # gated forms: no weight
    return [Target(dst + "norm.weight", (weight,), fix), Target(dst + "modulation.weight", mod_w, fix),
            Target(dst + "modulation.bias", mod_b, fix)]


def plan_lingbot_init(policy, shapes: dict[str, tuple[int, ...]]) -> LingbotPlan:
    """Check a LingBot-VLA checkpoint (names -> shapes) against `policy` and say where each tensor goes.

    Pure on names and shapes, so it runs on a policy built on the meta device. Raises LingbotCheckpointError
    listing every problem found.
    """
    cfg, model = policy.config, policy.model
    own = {k: tuple(v.shape) for k, v in policy.state_dict().items()}
    keys = set(shapes)
    if not any(k.startswith(VLM) for k in keys):
        raise LingbotCheckpointError(
            f"`pretrained_lingbot_path` holds no LingBot-VLA tensors (none named {VLM}*; first names: "
            f"{sorted(keys)[:5]}). Give a LingBot-VLA checkpoint as its save_model_weights writes it."
        )
    refused = sorted({why for k in keys for part, why in REFUSED if part in k})
    if refused:
        raise LingbotCheckpointError("Cannot initialise from this LingBot-VLA checkpoint: " + "; ".join(refused)
                                     + ". Leave `pretrained_lingbot_path` unset for this checkpoint.")

    problems: list[str] = []
    # Depths: expert layer j reads VLM layer j in LingBot-VLA (QwenvlWithExpertModel.forward loops over the VLM's
    # layers and indexes the expert's with the same number).
    n_vlm, n_exp = _layer_count(keys, VLM + "model.layers."), _layer_count(keys, EXPERT + "layers.")
    n_vis = _layer_count(keys, VLM + "visual.blocks.")
    dims = model.backbone.dims
    our_vis = _layer_count(own, "model.backbone.vlm.visual.blocks.")
    if n_vlm != dims.num_layers:
        problems.append(f"the checkpoint's VLM has {n_vlm} layers, this policy's {dims.num_layers}: set "
                        "`pretrained_backbone_path` to the Qwen2.5-VL LingBot-VLA was built on (or scratch.vlm_num_layers)")
    if n_vis != our_vis:
        problems.append(f"the checkpoint's vision tower has {n_vis} blocks, this policy's {our_vis}: set "
                        "`pretrained_backbone_path` to the Qwen2.5-VL LingBot-VLA was built on (or scratch.vision_depth)")
    if n_exp != len(model.expert.layers) or model.expert_layer_map != list(range(n_exp)):
        problems.append(f"the checkpoint's action expert has {n_exp} layers (one per VLM layer), this policy's "
                        f"{len(model.expert.layers)}: set `expert_depth`=0 (as deep as the VLM)")
    if dims.rope_theta != LINGBOT_ROPE_THETA:
        problems.append(f"LingBot-VLA applies RoPE with base {LINGBOT_ROPE_THETA:g} in the VLM and the expert "
                        f"(lingbotvla/models/vla/pi0/utils.py apply_rope); this policy uses {dims.rope_theta:g}: set "
                        f"`rope_theta`={LINGBOT_ROPE_THETA:g}")
    if dims.rms_norm_eps != LINGBOT_EXPERT_EPS:
        problems.append(f"LingBot-VLA's expert norms use eps {LINGBOT_EXPERT_EPS:g}, this policy's "
                        f"{dims.rms_norm_eps:g} (the VLM's): set `pretrained_backbone_path` to the Qwen2.5-VL "
                        f"LingBot-VLA was built on, or `scratch.vlm_rms_norm_eps`={LINGBOT_EXPERT_EPS:g} for a random-init VLM")
    if problems:
        raise LingbotCheckpointError("LingBot-VLA checkpoint does not fit this policy: " + "; ".join(problems) + ".")

    targets: list[Target] = []
    # Backbone: the same Qwen2.5-VL modules under other parents (leaf names as in qwenvl_in_vla.py).
    vlm_fix = "`pretrained_backbone_path` (the Qwen2.5-VL LingBot-VLA was built on)"
    for key in own:
        if key.startswith("model.backbone.vlm.visual."):
            src, fix = VLM + "visual." + key.removeprefix("model.backbone.vlm.visual."), \
                vlm_fix + " or scratch.vision_hidden_size / vision_num_heads / vision_intermediate_size"
        elif key.startswith("model.backbone.vlm.language_model."):
            src = VLM + "model." + key.removeprefix("model.backbone.vlm.language_model.")
            fix = vlm_fix + (" or scratch.vlm_vocab_size" if "embed_tokens" in key else
                             " or scratch.vlm_hidden_size / vlm_num_heads / vlm_num_kv_heads / vlm_intermediate_size")
        else:
            continue
        targets.append(Target(key, (Part(src),), fix))

    # Action expert (Qwen2DecoderLayer in modeling_lingbot_vla.py): q/k/v with bias, o_proj and MLP without.
    forms: dict[str, str] = {}
    norm_forms = []
    for j in range(n_exp):
        src, dst = f"{EXPERT}layers.{j}.", f"model.expert.layers.{j}."
        for name, fix in (("q_proj", "expert_width / expert_num_heads"),
                          ("k_proj", "expert_width (KV heads and head_dim follow the VLM)"),
                          ("v_proj", "expert_width (KV heads and head_dim follow the VLM)")):
            for leaf in ("weight", "bias"):
                targets.append(Target(f"{dst}{name}.{leaf}", (Part(f"{src}self_attn.{name}.{leaf}"),), fix))
        targets.append(Target(dst + "o_proj.weight", (Part(src + "self_attn.o_proj.weight"),),
                              "expert_width / expert_num_heads"))
        for name in ("gate_proj", "up_proj", "down_proj"):
            targets.append(Target(f"{dst}mlp.{name}.weight", (Part(f"{src}mlp.{name}.weight"),),
                                  "expert_width / expert_intermediate_size"))
        for lb, ours in (("input_layernorm.", "attn_norm."), ("post_attention_layernorm.", "mlp_norm.")):
            form = _norm_form(keys, src + lb)
            if form is None:
                problems.append(f"missing LingBot-VLA tensor `{src + lb}weight` (or its AdaRMS gamma/beta), needed "
                                f"for EvoScene `{dst + ours}*`")
                continue
            norm_forms.append(form)
            targets += _norm_targets(src + lb, dst + ours, form, "expert_width")
    final_form = _norm_form(keys, EXPERT + "norm.")
    if final_form is None:
        problems.append(f"missing LingBot-VLA tensor `{EXPERT}norm.weight`, needed for EvoScene "
                        "`model.expert.final_norm.*`")
    else:
        targets += _norm_targets(EXPERT + "norm.", "model.expert.final_norm.", final_form, "expert_width")
    layer_forms = sorted(set(norm_forms))
    forms["expert norms"] = ", ".join(FORM_NAMES[f] for f in layer_forms) or "none"
    forms["final norm"] = FORM_NAMES.get(final_form, "none")

    # Flow time. LingBot-VLA's `embed_suffix`: with separate_time_proj the AdaRMS condition is
    # silu(time_mlp_out(silu(time_mlp_in(sincos τ)))) and actions enter as action_in_proj(a); without it the
    # condition is sincos τ itself and each action token is action_time_mlp_out(silu(action_time_mlp_in(
    # [action_in_proj(a), sincos τ]))). Both must be matched, or its AdaRMS / action weights would read other inputs.
    adaptive = any(f != PLAIN for f in norm_forms + [final_form])
    has_time_mlp = HEADS + "time_mlp_in.weight" in keys
    has_action_time = HEADS + "action_time_mlp_in.weight" in keys
    if adaptive:
        lingbot_cond = "mlp_silu" if has_time_mlp else "sinusoidal"
        forms["AdaRMS condition"] = lingbot_cond
        if cfg.expert_time_conditioning != lingbot_cond:
            problems.append(
                f"LingBot-VLA conditions its AdaRMS norms on {_COND_WORDS[lingbot_cond]}, this policy on "
                f"{_COND_WORDS[cfg.expert_time_conditioning]}: set `expert_time_conditioning`=\"{lingbot_cond}\"")
    else:
        forms["AdaRMS condition"] = "none (LingBot-VLA trained without adanorm_time)"
    if has_action_time != cfg.action_time_mlp:
        problems.append(
            "LingBot-VLA " + ("fuses flow time into each action token (action_time_mlp_in/out)" if has_action_time
                              else "has no action-time MLP (separate_time_proj)")
            + f": set `action_time_mlp`={str(has_action_time).lower()}")
    forms["action-time MLP"] = "yes" if has_action_time else "no"
    if has_time_mlp and model.expert.time_mlp is not None:
        for i, name in ((0, "time_mlp_in"), (2, "time_mlp_out")):
            for leaf in ("weight", "bias"):
                targets.append(Target(f"model.expert.time_mlp.{i}.{leaf}", (Part(f"{HEADS}{name}.{leaf}"),),
                                      "expert_width"))
    if has_action_time and model.action_time_mlp is not None:
        for i, name in ((0, "action_time_mlp_in"), (2, "action_time_mlp_out")):
            for leaf in ("weight", "bias"):
                targets.append(Target(f"model.action_time_mlp.{i}.{leaf}", (Part(f"{HEADS}{name}.{leaf}"),),
                                      "expert_width"))

    # State and action projections (FlowMatching.state_proj / action_in_proj / action_out_proj). LingBot-VLA pads
    # state and action with zeros to max_state_dim / max_action_dim (lingbotvla/data/vla_data/transform.py).
    s_fix = ("`lingbot_slice_robot_dims` (true loads the leading columns where LingBot-VLA's zero-padded "
             f"max_state_dim exceeds the dataset's {policy.state_dim} state dims)")
    a_fix = ("`lingbot_slice_robot_dims` (true loads the leading dims where LingBot-VLA's zero-padded "
             f"max_action_dim exceeds the dataset's {policy.action_dim} action dims)")
    targets += [
        Target("model.state_in.weight", (Part(HEADS + "state_proj.weight", narrow_dim=1),), s_fix),
        Target("model.state_in.bias", (Part(HEADS + "state_proj.bias"),), "expert_width"),
        Target("model.action_in.weight", (Part(HEADS + "action_in_proj.weight", narrow_dim=1),), a_fix),
        Target("model.action_in.bias", (Part(HEADS + "action_in_proj.bias"),), "expert_width"),
        Target("model.action_out.weight", (Part(HEADS + "action_out_proj.weight", narrow_dim=0),), a_fix),
        Target("model.action_out.bias", (Part(HEADS + "action_out_proj.bias", narrow_dim=0),), a_fix),
    ]

    plan = LingbotPlan(targets=[], dropped={}, new={}, forms=forms)
    consumed: set[str] = set()
    for t in targets:
        if t.key not in own:
            problems.append(f"EvoScene has no tensor `{t.key}` for LingBot-VLA `{t.parts[0].source}`")
            continue
        problems += _check_target(t, own[t.key], shapes, cfg.lingbot_slice_robot_dims, plan)
        consumed |= {p.source for p in t.parts if p.source}
        plan.targets.append(t)

    unexpected = []
    for k in sorted(keys - consumed):
        why = next((w for prefix, w in DROPPED if k.startswith(prefix)), None)
        if why is None:
            unexpected.append(k)
        else:
            plan.dropped[k] = why
    if unexpected:
        problems.append(f"{len(unexpected)} LingBot-VLA tensors are neither mapped nor deliberately dropped: "
                        + ", ".join(f"`{k}`" for k in unexpected[:10]) + (" ..." if len(unexpected) > 10 else ""))
    targeted = {t.key for t in targets}
    allowed_new = NEW + (() if adaptive else (TIME_MLP_NEW,))
    for k in own:
        if k in targeted:
            continue
        what = next((w for prefix, w in allowed_new if k.startswith(prefix)), None)
        if what is None:
            problems.append(f"EvoScene tensor `{k}` has no LingBot-VLA source and is not one of EvoScene's own "
                            "modules (lingbot_init.py needs a rule for it)")
        else:
            plan.new[k] = what
    if problems:
        raise LingbotCheckpointError(
            f"LingBot-VLA checkpoint does not fit this policy ({len(problems)} problems):\n  - "
            + "\n  - ".join(problems[:20]) + ("\n  - ..." if len(problems) > 20 else ""))

    if plan.narrowed:
        plan.notes.append("leading robot dims only (lingbot_slice_robot_dims): " + "; ".join(plan.narrowed))
    if any(k.startswith(HEADS + "depth_align_head.") for k in plan.dropped) and \
            HEADS + "depth_align_head.0.weight" not in keys:
        plan.notes.append("this looks like LingBot-VLA-Depth with align mode 'query', whose prefix also held learned "
                          "task tokens between the image and language tokens; EvoScene's prefix has none (its "
                          "observation slots come after the language), so language positions differ from its training")
    return plan


_COND_WORDS = {
    "mlp": "Linear-SiLU-Linear of the sine-cosine time features",
    "sinusoidal": "the sine-cosine time features themselves (no time MLP)",
    "mlp_silu": "Linear-SiLU-Linear-SiLU of the sine-cosine time features (time_mlp_in/out)",
}


def _check_target(t: Target, own_shape: tuple[int, ...], shapes, allow_narrow: bool, plan: LingbotPlan) -> list[str]:
    n = len(t.parts)
    block = (own_shape[0] // n, *own_shape[1:]) if n > 1 else own_shape
    problems = []
    for p in t.parts:
        if p.source is None:
            continue
        if p.source not in shapes:
            problems.append(f"missing LingBot-VLA tensor `{p.source}`, needed for EvoScene `{t.key}`")
            continue
        src = shapes[p.source]
        want = (block[0] * p.chunks, *block[1:]) if block else block
        if src == want:
            continue
        cuttable = (p.narrow_dim is not None and len(src) == len(want) and src[p.narrow_dim] > want[p.narrow_dim]
                    and all(a == b for i, (a, b) in enumerate(zip(src, want)) if i != p.narrow_dim))
        if cuttable and allow_narrow:
            plan.narrowed.append(f"{p.source} {src} -> {t.key} {own_shape}")
            continue
        whole = "" if n == 1 and p.chunks == 1 else f" (for its block of {own_shape})"
        problems.append(f"LingBot-VLA `{p.source}` has shape {src} but EvoScene `{t.key}` needs {want}{whole}; "
                        f"change {t.fix}")
    return problems


# --- loading ------------------------------------------------------------------------------------------------
@torch.no_grad()
def init_from_lingbot(policy, files: list[Path] | None = None) -> LingbotInitReport:
    """Load `policy.config.pretrained_lingbot_path` into `policy` (checked in full first) and log the summary."""
    from safetensors import safe_open

    path = policy.config.pretrained_lingbot_path
    ckpt = LingbotCheckpoint(files if files is not None else lingbot_checkpoint_files(path))
    plan = plan_lingbot_init(policy, ckpt.shapes)
    own = policy.state_dict()  # tensors share storage with the parameters
    loaded: dict[str, tuple[str, ...]] = {}
    with ExitStack() as stack:
        handles = {f: stack.enter_context(safe_open(str(f), framework="pt")) for f in ckpt.files}
        for t in plan.targets:
            dst = own[t.key]
            block = (dst.shape[0] // len(t.parts), *dst.shape[1:]) if len(t.parts) > 1 else tuple(dst.shape)
            pieces = []
            for p in t.parts:
                if p.source is None:
                    pieces.append(torch.full(block, p.add, dtype=torch.float32))
                    continue
                x = handles[ckpt.file_of[p.source]].get_tensor(p.source).float()
                if p.chunks > 1:
                    x = x.chunk(p.chunks, dim=0)[p.chunk]
                if p.narrow_dim is not None and x.shape[p.narrow_dim] != block[p.narrow_dim]:
                    x = x.narrow(p.narrow_dim, 0, block[p.narrow_dim])
                pieces.append(x + p.add if p.add else x)
            dst.copy_(torch.cat(pieces, dim=0) if len(pieces) > 1 else pieces[0])
            loaded[t.key] = tuple(p.source for p in t.parts if p.source)
    report = LingbotInitReport(path=str(path), loaded=loaded, dropped=plan.dropped, new=plan.new, forms=plan.forms,
                               notes=plan.notes)
    logger.info(report.summary())
    return report


__all__ = ["LingbotCheckpointError", "LingbotInitReport", "init_from_lingbot", "lingbot_checkpoint_files",
           "plan_lingbot_init"]
