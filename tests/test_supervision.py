"""Training-only supervision: loss hooks, the Geometric Anchor, the Scene Predictor and its mask."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import make_batch, tiny_config
from safetensors.torch import load_file
from subprocess_limits import FRESH_PYTHON_TIMEOUT_S
from teacher_data import synthetic_cache

from lerobot_evoscene.configuration_evoscene import EvoSceneConfig, EvoSceneConfigError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.supervision.hooks import LossHook, register_loss_hook
from lerobot_evoscene.supervision.predictor_mask import PredictorLayout, scene_predictor_mask

ALL = ["geo", "rep", "pred"]
AUX = dict(aux_width=32, aux_num_heads=2)


@register_loss_hook("test_probe")
class ProbeHook(LossHook):
    """Registered from outside the package: a learnable scale of s_p, and a window onto the context."""

    def __init__(self, config, dims):
        super().__init__(weight=0.5)
        self.scale = torch.nn.Parameter(torch.tensor(2.0))
        self.ctx = None

    def forward(self, ctx):
        self.ctx = ctx
        return (self.scale * ctx.s_p.float()).pow(2).mean(dim=(1, 2))


def hooked_policy(hooks, seed=0, **overrides):
    torch.manual_seed(seed)
    cfg = tiny_config(loss_hooks=list(hooks), **{**AUX, **overrides})
    policy = EvoScenePolicy(cfg)
    cache = synthetic_cache(cfg)
    for hook in policy.loss_hooks.values():
        if hasattr(hook, "bind_teacher_cache"):
            hook.bind_teacher_cache(cache)
    return policy


def batch_for(policy, b=2, seed=0, index=(3, 25)):
    batch = make_batch(policy.config, b=b, seed=seed)
    batch["index"] = torch.tensor(index[:b])
    return batch


# --- the hook mechanism --------------------------------------------------------------------------------------
def test_external_hook_adds_its_term_and_stays_out_of_the_export(tmp_path):
    from lerobot_evoscene.tools.export import export_deployment

    with_hook = hooked_policy(["test_probe"])
    without = EvoScenePolicy(tiny_config(**AUX))
    without.load_state_dict({k: v for k, v in with_hook.state_dict().items() if not k.startswith("loss_hooks.")})
    batch = batch_for(with_hook)
    torch.manual_seed(7)
    loss, logs = with_hook.forward(batch)
    torch.manual_seed(7)
    base, base_logs = without.forward(batch)
    term = with_hook.loss_hooks["test_probe"](with_hook.loss_hooks["test_probe"].ctx).mean()
    assert "test_probe" in logs and "test_probe" not in base_logs
    torch.testing.assert_close(loss - base, 0.5 * term)
    assert logs["test_probe"] == pytest.approx(term.item())

    with_hook.save_pretrained(tmp_path / "train")
    assert any(k.startswith("loss_hooks.test_probe") for k in load_file(tmp_path / "train" / "model.safetensors"))
    export_deployment(tmp_path / "train", tmp_path / "deploy")
    exported = load_file(tmp_path / "deploy" / "model.safetensors")
    assert not any(k.startswith("loss_hooks.") for k in exported)
    assert json.loads((tmp_path / "deploy" / "config.json").read_text())["loss_hooks"] == []


def test_full_supervision_logs_every_term_and_exports_none_of_it(tmp_path):
    policy = hooked_policy(ALL)
    loss, logs = policy.forward(batch_for(policy))
    assert set(logs) == {"act_fm", "scene_fm", "geo", "rep", "pred", "loss"}
    assert all(torch.isfinite(torch.tensor(v)) for v in logs.values())
    per_sample, _ = policy.forward(batch_for(policy), reduction="none")
    assert per_sample.shape == (2,)
    # (g_3D, W_proj) exist once: the global anchor owns them, the Scene Predictor borrows them.
    keys = list(policy.state_dict())
    assert any(k.startswith("loss_hooks.rep.decoder.") for k in keys)
    assert not any(k.startswith("loss_hooks.pred.own_decoder") for k in keys)
    alone = hooked_policy(["pred"])
    assert any(k.startswith("loss_hooks.pred.own_decoder.") for k in alone.state_dict())

    deploy = EvoScenePolicy(tiny_config(**AUX))
    deploy.load_state_dict({k: v for k, v in policy.state_dict().items() if not k.startswith("loss_hooks.")})
    assert not any(k.startswith("loss_hooks.") for k in deploy.state_dict())


def test_every_hook_parameter_gets_a_gradient():
    """lerobot-train's DDP (find_unused_parameters=True) needs no parameter left without a gradient."""
    for hooks in (ALL, ["pred"], ["geo"]):
        policy = hooked_policy(hooks)
        loss, _ = policy.forward(batch_for(policy))
        loss.backward()
        missing = [n for n, p in policy.loss_hooks.named_parameters() if p.requires_grad and p.grad is None]
        assert not missing, (hooks, missing)


# --- where each term's gradient goes ------------------------------------------------------------------------
def _reached(loss, policy):
    params = [(n, p) for n, p in policy.named_parameters() if p.requires_grad]
    grads = torch.autograd.grad(loss, [p for _, p in params], allow_unused=True, retain_graph=True)
    return {n for (n, _), g in zip(params, grads) if g is not None and g.abs().sum() > 0}


def test_each_term_reaches_only_its_modules():
    policy = hooked_policy(ALL + ["test_probe"])
    policy.forward(batch_for(policy))
    ctx = policy.loss_hooks["test_probe"].ctx
    hooks = policy.loss_hooks

    def under(names, prefix):
        return {n for n in names if n.startswith(prefix)}

    geo = _reached(hooks["geo"](ctx).mean(), policy)
    assert "model.scene_prefix.obs_slots" in geo
    assert under(geo, "loss_hooks.") == {f"loss_hooks.geo.{n}" for n, _ in hooks["geo"].named_parameters()}
    assert not under(geo, "model.expert") and "model.action_out.weight" not in geo

    rep = _reached(hooks["rep"](ctx).mean(), policy)
    assert under(rep, "loss_hooks.") == {f"loss_hooks.rep.{n}" for n, _ in hooks["rep"].named_parameters()}
    assert "model.scene_prefix.obs_slots" in rep and not under(rep, "model.expert")

    pred = _reached(hooks["pred"](ctx).mean(), policy)
    assert under(pred, "loss_hooks.pred.predictor.") == {
        f"loss_hooks.pred.predictor.{n}" for n, _ in hooks["pred"].predictor.named_parameters()}
    assert under(pred, "loss_hooks.rep.decoder.")  # the shared (g_3D, W_proj)
    assert not under(pred, "loss_hooks.geo.") and not under(pred, "model.expert")

    # Stop-gradient on z_0: the scene flow matching trains the expert, never the Scene Predictor.
    scene_fm = _reached(ctx.scene_velocity.pow(2).mean(), policy)
    assert under(scene_fm, "model.expert") and not under(scene_fm, "loss_hooks.")
    assert ctx.scene_target is not None and not ctx.scene_target.requires_grad
    # Frozen teachers: targets are constants.
    assert not hooks["rep"].teacher_targets(ctx, "scene").requires_grad


@pytest.mark.parametrize("name", ALL)
def test_each_loss_decreases_when_trained_alone(name):
    policy = hooked_policy([name, "test_probe"], image_size=28)  # one image token per view: a fast step
    batch = batch_for(policy)
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    hook, probe = policy.loss_hooks[name], policy.loss_hooks["test_probe"]
    values = []
    for _ in range(15):
        policy.forward(batch)
        loss = hook(probe.ctx).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        values.append(loss.item())
    assert values[-1] < 0.85 * values[0], values


def test_rep_and_pred_decode_in_one_g3d_pass_equal_to_separate_decodes():
    from lerobot_evoscene.supervision.geometric_anchor import decode_scenes, layer_norm_l1

    policy = hooked_policy(["rep", "pred", "test_probe"])
    decoder = policy.loss_hooks["rep"].decoder
    calls = []
    decoder.register_forward_hook(lambda module, args, out: calls.append(args[0].shape[0]))
    _, logs = policy.forward(batch_for(policy))
    b, k = 2, len(policy.config.key_frame_offsets)
    assert calls == [b + b * k]  # s_p and the K predicted scenes of each row, together
    ctx = policy.loss_hooks["test_probe"].ctx
    current, future = decode_scenes(ctx, decoder)
    s_hat = ctx.extras["pred.scene"]
    with torch.no_grad():
        torch.testing.assert_close(current, decoder(ctx.s_p), atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(future, decoder(s_hat.flatten(0, 1)).unflatten(0, (b, k)), atol=1e-5, rtol=1e-5)
        rep = layer_norm_l1(decoder(ctx.s_p), policy.loss_hooks["rep"].teacher_targets(ctx, "scene")).mean()
    assert logs["rep"] == pytest.approx(rep.item(), rel=1e-5)

    # A decode asked for before the Scene Predictor handed over ŝ is redone once ŝ is there.
    from lerobot_evoscene.supervision.geometric_anchor import FUTURE_SCENES_KEY

    ctx.extras.clear()
    assert decode_scenes(ctx, decoder)[1] is None
    ctx.extras[FUTURE_SCENES_KEY] = s_hat
    torch.testing.assert_close(decode_scenes(ctx, decoder)[1], future)


def test_g3d_decodes_in_fp32_under_a_bf16_backbone():
    policy = hooked_policy(["rep", "pred", "test_probe"], dtype="bfloat16")
    dtypes = []
    policy.loss_hooks["rep"].decoder.register_forward_hook(lambda module, args, out: dtypes.append(args[0].dtype))
    _, logs = policy.forward(batch_for(policy))
    assert policy.loss_hooks["test_probe"].ctx.s_p.dtype == torch.bfloat16
    assert dtypes == [torch.float32] and all(torch.isfinite(torch.tensor([logs["rep"], logs["pred"]])))


def test_scene_depth_diagnostic_refuses_a_checkpoint_without_trained_geo_weights(tmp_path):
    from safetensors.torch import save_file

    from lerobot_evoscene.tools.diagnostics import decode_scene_depth

    policy = hooked_policy(["geo"])
    policy.save_pretrained(tmp_path)
    weights = load_file(tmp_path / "model.safetensors")
    save_file({k: v for k, v in weights.items() if not k.startswith("loss_hooks.geo.")}, tmp_path / "model.safetensors")
    with pytest.raises(ValueError, match="no trained `geo` head"):
        decode_scene_depth(tmp_path, tmp_path / "no_dataset_needed", "local/none", 0)


# --- Scene Predictor --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n_prior,chunk,offsets", [(1, 1, (1,)), (3, 8, (2, 5, 8)), (2, 10, (1, 4)), (4, 16, (16,))])
def test_predictor_mask_rules(n_prior, chunk, offsets):
    lay = PredictorLayout(n_prior, chunk, offsets)
    m = scene_predictor_mask(lay)
    a0 = lay.actions.start
    assert m.shape == (lay.length, lay.length) and m.diagonal().all()
    assert m[0].sum() == 1  # r_t sees itself only
    assert m[lay.scene, : lay.scene.stop].all() and not m[lay.scene, lay.scene.stop :].any()
    for j in range(chunk):
        assert m[a0 + j, : a0 + j + 1].all() and not m[a0 + j, a0 + j + 1 :].any()  # causal actions
    for i, k in enumerate(offsets):
        rows = lay.query(i)
        assert m[rows, : lay.scene.stop].all()
        sees = m[rows][:, lay.actions]
        assert sees[:, :k].all() and not sees[:, k:].any()  # a_t..a_{t+k_i-1}, nothing later
        for j in range(len(offsets)):
            assert m[rows][:, lay.query(j)].all() == (j <= i) and m[rows][:, lay.query(j)].any() == (j <= i)
    # Nothing but a query group reads a query group.
    assert not m[: lay.query(0).start, lay.query(0).start :].any()


def test_prediction_for_key_frame_ignores_later_actions():
    policy = hooked_policy(["pred"])
    predictor = policy.loss_hooks["pred"].predictor
    offsets = policy.config.key_frame_offsets
    g = torch.Generator().manual_seed(0)
    d = policy.model.hidden_size
    state, s_p = torch.randn(2, 10, generator=g), torch.randn(2, policy.config.n_prior_slots, d, generator=g)
    actions = torch.randn(2, policy.config.chunk_size, 4, generator=g)
    base = predictor(state, s_p, actions)
    assert base.shape == (2, len(offsets), policy.config.n_prior_slots, d)
    for i, k in enumerate(offsets):
        changed = actions.clone()
        changed[:, k:] = torch.randn(changed[:, k:].shape, generator=g) * 5
        out = predictor(state, s_p, changed)
        torch.testing.assert_close(out[:, : i + 1], base[:, : i + 1])  # q_1..q_i never read a_{t+k_i}, ...
        if k < policy.config.chunk_size:
            assert not torch.allclose(out[:, i + 1 :], base[:, i + 1 :])
        earlier = actions.clone()
        earlier[:, k - 1] += 1.0
        assert not torch.allclose(predictor(state, s_p, earlier)[:, i], base[:, i])


def test_pred_layer_norm_switch_selects_the_paper_form():
    ln = hooked_policy(["pred", "test_probe"])
    raw = hooked_policy(["pred", "test_probe"], pred_layer_norm=False)
    batch = batch_for(ln)
    for p in (ln, raw):
        p.forward(batch)
    hook_ln, hook_raw = ln.loss_hooks["pred"], raw.loss_hooks["pred"]
    ctx = raw.loss_hooks["test_probe"].ctx
    s_hat = ctx.extras["pred.scene"]
    b, k, n, d = s_hat.shape
    decoder = hook_raw.own_decoder
    decoded = decoder(s_hat.reshape(b * k, n, d)).reshape(b, k, *decoder.queries.shape[:2], -1)
    target = hook_raw.teacher_targets(ctx, "scene", hook_raw.offsets)
    torch.testing.assert_close(hook_raw(ctx), (decoded - target).abs().flatten(1).mean(1))
    assert hook_ln.layer_norm and not hook_raw.layer_norm


# --- wiring -----------------------------------------------------------------------------------------------------
def test_preprocessor_keeps_the_frame_index_the_targets_are_looked_up_by():
    from lerobot.utils.constants import ACTION, OBS_STATE

    from lerobot_evoscene.processor_evoscene import make_evoscene_pre_post_processors

    cfg = tiny_config()
    stats = {OBS_STATE: {"mean": torch.zeros(10), "std": torch.ones(10)},
             ACTION: {"mean": torch.zeros(4), "std": torch.ones(4)}}
    pre, _ = make_evoscene_pre_post_processors(cfg, stats)
    raw = make_batch(cfg)
    raw = {k: v for k, v in raw.items() if not k.startswith("observation.language")}
    raw.update(task=["pick", "place"], index=torch.tensor([4, 9]), episode_index=torch.tensor([0, 1]),
               **{"teacher.depth.head": torch.zeros(2, 8, 8)})
    out = pre(raw)
    assert out["index"].tolist() == [4, 9] and out["episode_index"].tolist() == [0, 1]
    assert "teacher.depth.head" not in out  # why the targets come from the cache, not the batch


def test_unbound_hook_says_how_to_bind():
    policy = EvoScenePolicy(tiny_config(loss_hooks=["rep"], **AUX))
    with pytest.raises(RuntimeError, match="No teacher features are bound"):
        policy.forward(batch_for(policy))


def test_deployment_neither_imports_nor_builds_the_supervision():
    code = (
        "import sys; sys.path.insert(0, 'tests')\n"
        "from helpers import tiny_config, make_batch\n"
        "from lerobot_evoscene.modeling_evoscene import EvoScenePolicy\n"
        "p = EvoScenePolicy(tiny_config()); p.eval()\n"
        "p.select_action(make_batch(p.config, with_actions=False))\n"
        "bad = [m for m in sys.modules if m.startswith(('lerobot_evoscene.supervision', "
        "'lerobot_evoscene.teachers'))]\n"
        "assert not bad, bad\n"
        "assert len(p.loss_hooks) == 0\n"
    )
    root = Path(__file__).parents[1]
    subprocess.run([sys.executable, "-c", code], cwd=root, check=True, timeout=FRESH_PYTHON_TIMEOUT_S)


def test_supervision_config_errors_name_the_field():
    with pytest.raises(EvoSceneConfigError, match="template_bank_size.*perfect square"):
        tiny_config(template_bank_size=200)
    with pytest.raises(EvoSceneConfigError, match="aux_width.*aux_num_heads"):
        tiny_config(aux_width=30, aux_num_heads=4)
    with pytest.raises(EvoSceneConfigError, match="teacher_model_path"):
        tiny_config(loss_hooks=["geo"], teacher="hf_depth")
    with pytest.raises(EvoSceneConfigError, match="names a hook twice"):
        tiny_config(loss_hooks=["geo", "geo"])


# --- ablation presets ---------------------------------------------------------------------------------------------
ABLATIONS = {  # name: (hooks, prior at inference); the paper's additive table and LIBERO factorial
    "baseline": (set(), "cold"),
    "rep_pred": ({"rep", "pred"}, "cold"),
    "geo": ({"geo"}, "cold"),
    "prior": (set(), "recurrent"),
    "rep_pred_geo": ({"rep", "pred", "geo"}, "cold"),
    "rep_pred_prior": ({"rep", "pred"}, "recurrent"),
    "geo_prior": ({"geo"}, "recurrent"),
    "full": ({"rep", "pred", "geo"}, "recurrent"),
    "lingbot_vla": (set(), "cold"),  # also scene_prefix / scene_tokens off (tests/test_ablation_rows.py)
}
SWITCHES = ("loss_hooks", "prior_mode", "scene_prefix", "scene_tokens")


def test_ablation_presets_cover_every_row():
    presets = Path(__file__).parents[1] / "policy_configs"
    tiny = json.loads((presets / "evoscene_tiny.json").read_text())
    found = {p.stem.removeprefix("ablation_"): p for p in presets.glob("ablation_*.json")}
    assert set(found) == set(ABLATIONS)
    for name, (hooks, prior) in ABLATIONS.items():
        preset = json.loads(found[name].read_text())
        policy = preset["policy"]
        assert set(policy["loss_hooks"]) == hooks and policy["prior_mode"] == prior, name
        # Same run otherwise: only the supervision and prior switches differ from the tiny preset.
        assert {k: v for k, v in preset.items() if k != "policy"} == {k: v for k, v in tiny.items() if k != "policy"}
        rest = {k: v for k, v in policy.items() if k not in SWITCHES}
        assert rest == {k: v for k, v in tiny["policy"].items() if k not in SWITCHES}, name
        EvoSceneConfig.from_fields(**policy)
