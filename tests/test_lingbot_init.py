"""Initialising from a LingBot-VLA checkpoint: a tiny checkpoint in LingBot-VLA's layout, loaded strictly.

The layout below is written from LingBot-VLA's modules (lingbotvla/models/vla/pi0/modeling_lingbot_vla.py,
qwenvl_in_vla.py), not from our loader's rules, so the tests check the mapping against the source, not itself.
"""

import json
import logging
import shutil
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from helpers import ACTION_DIM, STATE_DIM, make_batch, tiny_config
from safetensors.torch import save_file

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.model.action_expert import sinusoidal_time_embedding
from lerobot_evoscene.model.lingbot_init import LingbotCheckpointError, plan_lingbot_init
from lerobot_evoscene.model.tokenizer import BYTE_TOKENIZER_NAME
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

TINY_PRESET = Path(__file__).parents[1] / "policy_configs" / "evoscene_tiny.json"
Q = "model.qwenvl_with_expert.qwenvl."  # FlowMatching.qwenvl_with_expert.qwenvl (Qwen2_5_VLForConditionalGeneration)
E = "model.qwenvl_with_expert.qwen_expert.model."  # .qwen_expert (Qwen2ForCausalLM).model


def preset_config(path=None, **overrides):
    """The tiny preset's sizes (keypoints routed to the prefix: the state route is refused) on the test features."""
    fields = json.loads(TINY_PRESET.read_text())["policy"]
    for k in ("type", "device", "push_to_hub", "optimizer_lr"):
        fields.pop(k)
    fields.update(keypoint_route="prefix", num_inference_steps=2, tokenizer_name=BYTE_TOKENIZER_NAME,
                  rope_theta=10000.0, vlm_rms_norm_eps=1e-6, expert_time_conditioning="sinusoidal",
                  action_time_mlp=True,
                  pretrained_lingbot_path=None if path is None else str(path))
    fields.update(overrides)
    return tiny_config(**fields)


def norm_shapes(prefix: str, form: str, w: int) -> dict:
    """Expert norm tensors: Qwen2RMSNorm (plain), OldAdaRMSNorm (scale_shift), AdaRMSNorm with split_gate_liner
    (gated) or nosplit_gate_liner (fused); AdaRMS cond_dim = expert width (replace_lnorm_with_adanorm)."""
    out = {}
    if form in ("plain", "scale_shift"):
        out[prefix + "weight"] = (w,)
    names = {"scale_shift": ("gamma", "beta"), "gated": ("gamma", "beta", "gate"), "fused": (), "plain": ()}[form]
    for n in names:
        out[f"{prefix}{n}.weight"], out[f"{prefix}{n}.bias"] = (w, w), (w,)
    if form == "fused":
        out[prefix + "gamma_beta_gate.weight"], out[prefix + "gamma_beta_gate.bias"] = (3 * w, w), (3 * w,)
    return out


def lingbot_layout(cfg, norms="scale_shift", final_norm="plain", separate_time_proj=False,
                   state_dim=STATE_DIM, action_dim=ACTION_DIM, extras=True) -> dict:
    """{name: shape} of LingbotVlaPolicy.state_dict() at `cfg`'s sizes. Defaults: the released form
    (configs/vla/robotwin_load20000h.yaml: adanorm_time, old_adanorm, no separate_time_proj)."""
    d, h, kv = cfg.scratch.vlm_hidden_size, cfg.scratch.vlm_num_heads, cfg.scratch.vlm_num_kv_heads
    hd, inter, vd, vi = d // h, cfg.scratch.vlm_intermediate_size, cfg.scratch.vision_hidden_size, cfg.scratch.vision_intermediate_size
    w, ei = cfg.expert_width, cfg.expert_intermediate_size or 4 * cfg.expert_width
    out = {Q + "visual.patch_embed.proj.weight": (vd, 3, 2, 14, 14)}  # Conv3d, no bias
    for b in range(cfg.scratch.vision_depth):  # Qwen2_5_VLVisionBlock
        p = f"{Q}visual.blocks.{b}."
        out |= {p + "norm1.weight": (vd,), p + "norm2.weight": (vd,), p + "attn.qkv.weight": (3 * vd, vd),
                p + "attn.qkv.bias": (3 * vd,), p + "attn.proj.weight": (vd, vd), p + "attn.proj.bias": (vd,)}
        for n, shape in (("gate_proj", (vi, vd)), ("up_proj", (vi, vd)), ("down_proj", (vd, vi))):
            out[f"{p}mlp.{n}.weight"], out[f"{p}mlp.{n}.bias"] = shape, shape[:1]
    m = vd * 4  # Qwen2_5_VLPatchMerger: context_dim * spatial_merge_size ** 2
    out |= {Q + "visual.merger.ln_q.weight": (vd,), Q + "visual.merger.mlp.0.weight": (m, m),
            Q + "visual.merger.mlp.0.bias": (m,), Q + "visual.merger.mlp.2.weight": (d, m),
            Q + "visual.merger.mlp.2.bias": (d,), Q + "model.embed_tokens.weight": (cfg.scratch.vlm_vocab_size, d),
            Q + "model.norm.weight": (d,)}

    def attention(p, width):  # Qwen2Attention / Qwen2_5_VLAttention: q, k, v with bias, o without
        return {p + "self_attn.q_proj.weight": (h * hd, width), p + "self_attn.q_proj.bias": (h * hd,),
                p + "self_attn.k_proj.weight": (kv * hd, width), p + "self_attn.k_proj.bias": (kv * hd,),
                p + "self_attn.v_proj.weight": (kv * hd, width), p + "self_attn.v_proj.bias": (kv * hd,),
                p + "self_attn.o_proj.weight": (width, h * hd)}

    def mlp(p, width, n):
        return {p + "mlp.gate_proj.weight": (n, width), p + "mlp.up_proj.weight": (n, width),
                p + "mlp.down_proj.weight": (width, n)}

    for layer in range(cfg.scratch.vlm_num_layers):
        p = f"{Q}model.layers.{layer}."
        out |= attention(p, d) | mlp(p, d, inter) | {p + "input_layernorm.weight": (d,),
                                                     p + "post_attention_layernorm.weight": (d,)}
        p = f"{E}layers.{layer}."  # the expert has the VLM's depth, heads and head_dim (QwenvlWithExpertConfig)
        out |= attention(p, w) | mlp(p, w, ei) | norm_shapes(p + "input_layernorm.", norms, w) \
            | norm_shapes(p + "post_attention_layernorm.", norms, w)
    out |= norm_shapes(E + "norm.", final_norm, w)
    out |= {"model.state_proj.weight": (w, state_dim), "model.state_proj.bias": (w,),
            "model.action_in_proj.weight": (w, action_dim), "model.action_in_proj.bias": (w,),
            "model.action_out_proj.weight": (action_dim, w), "model.action_out_proj.bias": (action_dim,)}
    if separate_time_proj:
        out |= {"model.time_mlp_in.weight": (w, w), "model.time_mlp_in.bias": (w,),
                "model.time_mlp_out.weight": (w, w), "model.time_mlp_out.bias": (w,)}
    else:
        out |= {"model.action_time_mlp_in.weight": (w, 2 * w), "model.action_time_mlp_in.bias": (w,),
                "model.action_time_mlp_out.weight": (w, w), "model.action_time_mlp_out.bias": (w,)}
    if extras:  # kept by use_lm_head, and LingBot-VLA-Depth's direct-mode alignment head (an MLP)
        out |= {Q + "lm_head.weight": (cfg.scratch.vlm_vocab_size, d), "model.depth_align_head.0.weight": (16, d),
                "model.depth_align_head.0.bias": (16,), "model.depth_align_head.2.weight": (8, 16),
                "model.depth_align_head.2.bias": (8,)}
    return out


def write_checkpoint(folder: Path, shapes: dict, shards: int = 2, seed: int = 0) -> dict:
    """Random bf16 tensors (LingBot-VLA saves bf16), as `save_model_weights` lays them out."""
    g = torch.Generator().manual_seed(seed)
    tensors = {k: torch.randn(s, generator=g).to(torch.bfloat16) for k, s in shapes.items()}
    folder.mkdir(parents=True, exist_ok=True)
    names = sorted(tensors)
    if shards == 1:
        save_file(tensors, str(folder / "model.safetensors"))
        return tensors
    weight_map = {}
    for i in range(shards):
        file = f"model-{i + 1:05d}-of-{shards:05d}.safetensors"
        part = {k: tensors[k] for k in names[i::shards]}
        save_file(part, str(folder / file))
        weight_map |= {k: file for k in part}
    (folder / "model.safetensors.index.json").write_text(json.dumps({"metadata": {}, "weight_map": weight_map}))
    return tensors


@pytest.fixture(scope="module")
def released(tmp_path_factory):
    """A tiny checkpoint in the released form, sharded, and the policy initialised from it."""
    folder = tmp_path_factory.mktemp("lingbot") / "lingbot-vla-tiny"
    cfg = preset_config(folder, loss_hooks=["rep"])
    tensors = write_checkpoint(folder, lingbot_layout(cfg))
    torch.manual_seed(0)
    return folder, tensors, EvoScenePolicy(cfg)


def straight_copies(cfg) -> dict:
    """EvoScene key -> LingBot-VLA key for every tensor that is copied as is."""
    pairs = {}
    for k in lingbot_layout(cfg, extras=False):
        if k.startswith(Q + "visual."):
            pairs["model.backbone.vlm.visual." + k.removeprefix(Q + "visual.")] = k
        elif k.startswith(Q + "model."):
            pairs["model.backbone.vlm.language_model." + k.removeprefix(Q + "model.")] = k
    for layer in range(cfg.scratch.vlm_num_layers):
        src, dst = f"{E}layers.{layer}.", f"model.expert.layers.{layer}."
        for n in ("q_proj", "k_proj", "v_proj"):
            for leaf in ("weight", "bias"):
                pairs[f"{dst}{n}.{leaf}"] = f"{src}self_attn.{n}.{leaf}"
        pairs[dst + "o_proj.weight"] = src + "self_attn.o_proj.weight"
        for n in ("gate_proj", "up_proj", "down_proj"):
            pairs[f"{dst}mlp.{n}.weight"] = f"{src}mlp.{n}.weight"
    for ours, theirs in (("state_in", "state_proj"), ("action_in", "action_in_proj"), ("action_out", "action_out_proj"),
                         ("action_time_mlp.0", "action_time_mlp_in"), ("action_time_mlp.2", "action_time_mlp_out")):
        pairs[f"model.{ours}.weight"], pairs[f"model.{ours}.bias"] = f"model.{theirs}.weight", f"model.{theirs}.bias"
    return pairs


def test_every_mapped_tensor_arrives_where_it_should(released):
    _, tensors, policy = released
    own = policy.state_dict()
    pairs = straight_copies(policy.config)
    for ours, theirs in pairs.items():
        assert torch.equal(own[ours], tensors[theirs].float()), (ours, theirs)
    w = policy.config.expert_width
    zeros = torch.zeros(w, w)
    for layer in range(policy.config.scratch.vlm_num_layers):
        for theirs, ours in (("input_layernorm", "attn_norm"), ("post_attention_layernorm", "mlp_norm")):
            src, dst = f"{E}layers.{layer}.{theirs}.", f"model.expert.layers.{layer}.{ours}."
            assert torch.equal(own[dst + "norm.weight"], tensors[src + "weight"].float())
            # OldAdaRMSNorm has no gate: ours is [scale = gamma | shift = beta | gate = 0].
            assert torch.equal(own[dst + "modulation.weight"], torch.cat(
                [tensors[src + "gamma.weight"].float(), tensors[src + "beta.weight"].float(), zeros]))
            assert torch.equal(own[dst + "modulation.bias"], torch.cat(
                [tensors[src + "gamma.bias"].float(), tensors[src + "beta.bias"].float(), torch.zeros(w)]))
    # The released final norm is a plain RMSNorm (old_adanorm leaves FixQwen2RMSNorm alone).
    assert torch.equal(own["model.expert.final_norm.norm.weight"], tensors[E + "norm.weight"].float())
    assert not own["model.expert.final_norm.modulation.weight"].any()
    assert policy.model.expert.time_mlp is None  # the AdaRMS condition is the sine-cosine features themselves
    report = policy.lingbot_init_report
    n_norm = 3 * (2 * policy.config.scratch.vlm_num_layers + 1)
    assert set(report.loaded) == set(pairs) | {k for k in report.loaded if "_norm." in k}
    assert len(report.loaded) == len(pairs) + n_norm


def test_summary_lists_dropped_and_new_tensors(released, caplog):
    folder, tensors, policy = released
    report = policy.lingbot_init_report
    assert set(report.dropped) == {Q + "lm_head.weight", *(k for k in tensors if "depth_align_head" in k)}
    assert "text output head" in report.dropped[Q + "lm_head.weight"]
    new = set(report.new)
    for prefix in ("model.scene_prefix.", "model.scene_token_embed", "model.scene_in.", "model.scene_out.",
                   "model.keypoints.", "loss_hooks.rep."):
        assert any(k.startswith(prefix) for k in new), prefix
    own = set(policy.state_dict())
    assert new | set(report.loaded) == own and not new & set(report.loaded)  # every EvoScene tensor accounted for
    loaded_sources = {s for srcs in report.loaded.values() for s in srcs}
    assert loaded_sources | set(report.dropped) == set(tensors)  # every LingBot-VLA tensor accounted for
    with caplog.at_level(logging.INFO, logger="lerobot_evoscene.model.lingbot_init"):
        EvoScenePolicy(policy.config)
    text = caplog.text
    assert "LingBot-VLA init from" in text and "dropped LingBot-VLA tensors" in text and "new EvoScene tensors" in text
    for needle in ("lm_head", "depth_align_head", "model.scene_prefix.", "model.keypoints.", "loss_hooks.rep."):
        assert needle in text, needle


def test_policy_initialised_from_lingbot_acts(released):
    _, _, policy = released
    policy.eval()
    policy.reset()
    action = policy.select_action(make_batch(policy.config, b=1, with_actions=False))
    assert action.shape == (1, ACTION_DIM) and torch.isfinite(action).all()


def test_reload_needs_no_lingbot_folder(released, tmp_path):
    folder, _, policy = released
    out = tmp_path / "ckpt"
    policy.save_pretrained(out)
    moved = tmp_path / "elsewhere"
    shutil.move(str(folder), moved)
    try:
        again = EvoScenePolicy.from_pretrained(out)
    finally:
        shutil.move(str(moved), folder)
    assert again.lingbot_init_report is None and again.config.pretrained_lingbot_path == str(folder)
    for k, v in policy.state_dict().items():
        if not k.startswith("loss_hooks."):
            assert torch.equal(again.state_dict()[k], v), k


# --- each AdaRMS form computes what LingBot-VLA's norm computes --------------------------------------------
def lingbot_norm(t: dict, prefix: str, form: str, x: torch.Tensor, cond: torch.Tensor):
    """LingBot-VLA's norms (modeling_lingbot_vla.py), written out: (normed x, residual gate or None)."""
    f = {k.removeprefix(prefix): v.float() for k, v in t.items() if k.startswith(prefix)}
    xn = x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + 1e-6)
    if form == "plain":
        return f["weight"] * xn, None
    if form == "fused":
        gamma, beta, gate = F.linear(cond, f["gamma_beta_gate.weight"], f["gamma_beta_gate.bias"])[:, None].chunk(3, -1)
    else:
        gamma, beta = (F.linear(cond, f[n + ".weight"], f[n + ".bias"])[:, None] for n in ("gamma", "beta"))
        gate = F.linear(cond, f["gate.weight"], f["gate.bias"])[:, None] if form == "gated" else None
    if form == "scale_shift":
        xn = f["weight"] * xn
    return (1 + gamma) * xn + beta, gate


def linear(t: dict, name: str, x: torch.Tensor) -> torch.Tensor:
    return F.linear(x, t[name + ".weight"].float(), t[name + ".bias"].float())


@pytest.mark.parametrize("form,final,separate", [
    ("scale_shift", "plain", False),  # released: adanorm_time + old_adanorm
    ("gated", "gated", True),  # split_gate_liner + final_norm_adanorm + separate_time_proj
    ("fused", "fused", True),  # nosplit_gate_liner + final_norm_adanorm + separate_time_proj
    ("plain", "plain", False),  # adanorm_time off: pi0's plain norms, time only in the action-time MLP
])
def test_adarms_forms_and_time_conditioning_match_lingbot(tmp_path, form, final, separate):
    cond_kind = "mlp_silu" if separate else ("sinusoidal" if form != "plain" else "mlp")
    cfg = preset_config(tmp_path, expert_time_conditioning=cond_kind, action_time_mlp=not separate,
                        vlm_num_layers=2, keypoints_per_view=0)
    t = write_checkpoint(tmp_path, lingbot_layout(cfg, norms=form, final_norm=final, separate_time_proj=separate,
                                                  extras=False), shards=1)
    policy = EvoScenePolicy(cfg)
    expert, w = policy.model.expert, cfg.expert_width
    g = torch.Generator().manual_seed(1)
    x, tau = torch.randn(2, 5, w, generator=g), torch.rand(2, generator=g)
    sincos = sinusoidal_time_embedding(tau, w, cfg.min_period, cfg.max_period)
    if separate:  # embed_suffix with separate_time_proj: silu(time_mlp_out(silu(time_mlp_in(sincos))))
        lingbot_cond = F.silu(linear(t, "model.time_mlp_out", F.silu(linear(t, "model.time_mlp_in", sincos))))
    else:
        lingbot_cond = sincos
    cond = sincos if expert.time_mlp is None else expert.time_mlp(sincos)
    if form != "plain":
        torch.testing.assert_close(cond, lingbot_cond)
    with torch.no_grad():
        for src, norm in ((f"{E}layers.1.input_layernorm.", expert.layers[1].attn_norm),
                          (f"{E}layers.0.post_attention_layernorm.", expert.layers[0].mlp_norm),
                          (E + "norm.", expert.final_norm)):
            y, gate = norm(x, cond)
            y_ref, gate_ref = lingbot_norm(t, src, form if "layers" in src else final, x, lingbot_cond)
            torch.testing.assert_close(y, y_ref)
            if "layers" in src:  # the residual is h + gate * f(y) in both (gate 1 when LingBot-VLA has none)
                torch.testing.assert_close(gate.expand_as(y), (gate_ref if gate_ref is not None else
                                                               torch.ones_like(y_ref)).expand_as(y))
        if not separate:  # embed_suffix: action_time_mlp_out(silu(action_time_mlp_in([action_in_proj(a), sincos])))
            a = torch.randn(2, cfg.chunk_size, ACTION_DIM, generator=g)
            hid = torch.cat([linear(t, "model.action_in_proj", a), sincos[:, None].expand(-1, a.shape[1], -1)], -1)
            ref = linear(t, "model.action_time_mlp_out", F.silu(linear(t, "model.action_time_mlp_in", hid)))
            torch.testing.assert_close(policy.model.embed_actions(a, tau), ref)
    report = policy.lingbot_init_report
    assert any(k.startswith("model.expert.time_mlp.") for k in report.new) == (form == "plain")
    loss, _ = policy.forward(make_batch(cfg, b=1))  # and it trains
    assert torch.isfinite(loss)


# --- strictness ---------------------------------------------------------------------------------------------
def plan_error(cfg, shapes) -> str:
    """The planner's error for `shapes` (names and shapes only: the policy is built on the meta device)."""
    cfg.pretrained_lingbot_path = None
    with torch.device("meta"):
        policy = EvoScenePolicy(cfg)
    with pytest.raises(LingbotCheckpointError) as e:
        plan_lingbot_init(policy, shapes)
    return str(e.value)


def test_wrong_shape_names_both_keys_both_shapes_and_the_field():
    cfg = preset_config()
    shapes = lingbot_layout(cfg)
    key = f"{E}layers.1.mlp.gate_proj.weight"
    shapes[key] = (96, cfg.expert_width)
    msg = plan_error(cfg, shapes)
    assert key in msg and "model.expert.layers.1.mlp.gate_proj.weight" in msg
    assert f"(96, {cfg.expert_width})" in msg and f"(256, {cfg.expert_width})" in msg
    assert "expert_intermediate_size" in msg


def test_missing_key_is_named():
    cfg = preset_config()
    shapes = lingbot_layout(cfg)
    key = f"{E}layers.0.self_attn.k_proj.bias"
    del shapes[key]
    msg = plan_error(cfg, shapes)
    assert f"missing LingBot-VLA tensor `{key}`" in msg and "model.expert.layers.0.k_proj.bias" in msg


def test_unexpected_key_is_named():
    cfg = preset_config()
    shapes = lingbot_layout(cfg) | {"model.subtask_head.weight": (3, 3)}
    msg = plan_error(cfg, shapes)
    assert "`model.subtask_head.weight`" in msg and "neither mapped nor deliberately dropped" in msg


@pytest.mark.parametrize("overrides,needle", [
    (dict(expert_time_conditioning="mlp"), 'expert_time_conditioning`="sinusoidal"'),
    (dict(action_time_mlp=False), "action_time_mlp`=true"),
    (dict(rope_theta=1e6), "rope_theta`=10000"),
    (dict(vlm_rms_norm_eps=1e-5), "vlm_rms_norm_eps`=1e-06"),
    (dict(expert_depth=2), "expert_depth"),
    (dict(vision_depth=1), "vision_depth"),
    (dict(expert_width=48), "expert_width"),
])
def test_differences_from_lingbot_are_refused_with_the_field_to_change(overrides, needle):
    cfg = preset_config()
    msg = plan_error(preset_config(**overrides), lingbot_layout(cfg))
    assert needle in msg, msg


def test_norm_qkv_and_expert_vision_are_refused():
    cfg = preset_config()
    qk = lingbot_layout(cfg) | {f"{E}layers.0.q_layernorm.weight": (16,), f"{E}layers.0.k_layernorm.weight": (16,)}
    assert "norm_qkv" in plan_error(cfg, qk)
    vis = lingbot_layout(cfg) | {"model.qwenvl_with_expert.expert_visual_mlp.0.weight": (8, 8)}
    assert "expert vision" in plan_error(cfg, vis)


def test_padded_robot_dims_need_the_switch_and_load_the_leading_dims(tmp_path):
    cfg = preset_config(tmp_path, keypoints_per_view=0, vlm_num_layers=2)
    shapes = lingbot_layout(cfg, state_dim=12, action_dim=6, extras=False)
    msg = plan_error(cfg, shapes)
    assert "model.state_proj.weight" in msg and "lingbot_slice_robot_dims" in msg and "max_state_dim" in msg
    t = write_checkpoint(tmp_path, shapes, shards=1)
    policy = EvoScenePolicy(preset_config(tmp_path, keypoints_per_view=0, vlm_num_layers=2,
                                          lingbot_slice_robot_dims=True))
    m = policy.model
    assert torch.equal(m.state_in.weight, t["model.state_proj.weight"].float()[:, :STATE_DIM])
    assert torch.equal(m.action_in.weight, t["model.action_in_proj.weight"].float()[:, :ACTION_DIM])
    assert torch.equal(m.action_out.weight, t["model.action_out_proj.weight"].float()[:ACTION_DIM])
    assert torch.equal(m.action_out.bias, t["model.action_out_proj.bias"].float()[:ACTION_DIM])
    assert any("leading robot dims" in n for n in policy.lingbot_init_report.notes)


def test_nothing_is_written_when_the_checkpoint_does_not_fit(tmp_path):
    cfg = preset_config(tmp_path, keypoints_per_view=0, vlm_num_layers=2)
    shapes = lingbot_layout(cfg, extras=False) | {"model.unknown.weight": (2,)}
    write_checkpoint(tmp_path, shapes, shards=1)
    with pytest.raises(LingbotCheckpointError, match="model.unknown.weight"):
        EvoScenePolicy(cfg)


# --- config validation --------------------------------------------------------------------------------------
def test_bad_folder_values_are_config_errors(tmp_path):
    with pytest.raises(EvoSceneConfigError, match="does not exist"):
        EvoScenePolicy(preset_config(tmp_path / "absent"))
    (tmp_path / "file.safetensors").write_bytes(b"")
    with pytest.raises(EvoSceneConfigError, match="is a file"):
        EvoScenePolicy(preset_config(tmp_path / "file.safetensors"))
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "model.pt").write_bytes(b"")
    with pytest.raises(EvoSceneConfigError, match="no .safetensors file.*mereg_dcp_to_hf"):
        EvoScenePolicy(preset_config(empty))
    sharded = tmp_path / "sharded"
    sharded.mkdir()
    (sharded / "model.safetensors.index.json").write_text(json.dumps({"weight_map": {"a": "model-1.safetensors"}}))
    with pytest.raises(EvoSceneConfigError, match="model-1.safetensors"):
        EvoScenePolicy(preset_config(sharded))


@pytest.mark.parametrize("overrides,needle", [
    (dict(pretrained_lingbot_path=""), "empty"),
    (dict(pretrained_lingbot_path="/models/x", pretrained_backbone_path="/models/x"), "both name"),
    (dict(pretrained_lingbot_path="/models/x", tokenizer_name=None), "tokenizer"),
    (dict(pretrained_lingbot_path="/models/x", keypoint_route="both"), "keypoint_route"),
    (dict(expert_time_conditioning="film"), "expert_time_conditioning"),
    (dict(rope_theta=-1.0), "rope_theta"),
])
def test_conflicting_config_values_name_the_field(overrides, needle):
    with pytest.raises(EvoSceneConfigError, match=needle):
        preset_config(**overrides)


def test_defaults_leave_existing_configs_unchanged():
    cfg = tiny_config()
    assert cfg.pretrained_lingbot_path is None and cfg.rope_theta == 0.0
    assert cfg.expert_time_conditioning == "mlp" and cfg.action_time_mlp is False
    policy = EvoScenePolicy(cfg)
    assert policy.model.action_time_mlp is None and policy.model.expert.time_mlp is not None
    assert policy.model.backbone.dims.rope_theta == 10000.0


def test_rope_theta_reaches_a_pretrained_backbone(tmp_path):
    from transformers import Qwen2_5_VLForConditionalGeneration

    from lerobot_evoscene.model.backbone import tiny_qwen2_5_vl_config

    cfg = tiny_config(rope_theta=1e6)  # save a backbone with base 1e6, then ask for LingBot-VLA's 1e4
    Qwen2_5_VLForConditionalGeneration(tiny_qwen2_5_vl_config(cfg)).save_pretrained(tmp_path)
    policy = EvoScenePolicy(tiny_config(pretrained_backbone_path=str(tmp_path), rope_theta=10000.0))
    rotary = policy.model.backbone.vlm.language_model.rotary_emb
    head_dim = cfg.scratch.vlm_hidden_size // cfg.scratch.vlm_num_heads
    expected = 1.0 / 10000.0 ** (torch.arange(0, head_dim, 2).float() / head_dim)
    torch.testing.assert_close(rotary.inv_freq, expected)
    assert policy.model.backbone.dims.rope_theta == 10000.0


def test_paper_preset_fits_the_released_lingbot_vla_4b_layout():
    """The paper preset at Qwen2.5-VL-3B sizes against LingBot-VLA-4B's layout (QwenvlWithExpertConfig defaults:
    expert 768 wide, 36 layers, 16 heads of 128, 2 KV heads, MLP 2752; max_state_dim = max_action_dim = 75)."""
    from test_presets import paper_policy_on_meta

    policy = paper_policy_on_meta()
    policy.config.lingbot_slice_robot_dims = True
    shapes = lingbot_layout(policy.config, state_dim=75, action_dim=75, extras=False)
    plan = plan_lingbot_init(policy, shapes)
    assert {k for k in shapes} == {p.source for t in plan.targets for p in t.parts if p.source}
    assert all(k.startswith("model.scene") for k in plan.new), sorted(plan.new)  # slots, scene tokens, in/out
