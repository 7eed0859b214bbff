"""Sampled key-frame offsets: a prior trained for any executed count (key_frame_sampling="sampled")."""

import logging

import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config
from teacher_data import synthetic_cache

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.model.key_frame_offsets import offsets_ending_at, sampled_offsets
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.supervision.predictor_mask import PredictorLayout, sampled_predictor_mask, scene_predictor_mask

OFFSETS = [2, 5, 8]  # chunk 8: the joint pass co-denoises the scene after 2, 5 and 8 actions
AUX = dict(aux_width=32, aux_num_heads=2)


def build(sampling="sampled", hooks=(), **kw):
    torch.manual_seed(0)
    cfg = tiny_config(chunk_size=8, n_action_steps=8, key_frame_offsets=OFFSETS, key_frame_sampling=sampling,
                      loss_hooks=list(hooks), **{**AUX, **kw})
    p = EvoScenePolicy(cfg)
    cache = synthetic_cache(cfg)
    for hook in p.loss_hooks.values():
        hook.bind_teacher_cache(cache)
    return p


def test_sampled_offsets_are_increasing_subsets_of_the_chunk_drawn_uniformly():
    g = torch.Generator().manual_seed(0)
    off = sampled_offsets(torch.randn(4000, 8, generator=g), 3)
    assert off.shape == (4000, 3) and off.dtype == torch.long
    assert (off[:, 1:] > off[:, :-1]).all() and off.min() == 1 and off.max() == 8
    counts = torch.bincount(off.flatten(), minlength=9)[1:].float()
    assert (counts / counts.sum() - 1 / 8).abs().max() < 0.02  # every step of the chunk, about equally often


@pytest.mark.parametrize("executed", range(1, 9))
def test_offsets_ending_at_hold_the_count(executed):
    off = offsets_ending_at(executed, 3, 8)
    assert executed in off and len(off) == 3 and off == sorted(set(off)) and 1 <= off[0] and off[-1] <= 8
    if executed >= 3:
        assert off[-1] == executed
    with pytest.raises(ValueError, match="1..chunk_size"):
        offsets_ending_at(9, 3, 8)


@torch.no_grad()
@pytest.mark.parametrize("sampling", ["fixed", "sampled"])
def test_the_scene_only_pass_is_the_joint_pass_scene(sampling):
    p = build(sampling).eval()
    batch = make_batch(p.config, b=2, seed=1, with_actions=False)
    inp = p._inputs(batch, training=False)
    a_noise, z_noise = fixed_noise(p, 2)
    prior = p.model.first_chunk_prior(2)
    _, scene, prefix = p._sample(inp, prior, (a_noise, z_noise), with_prefix=True)
    alone = p.model.sample_scene(prefix, inp.state, z_noise, OFFSETS)
    torch.testing.assert_close(alone, scene)  # scene tokens never read the action tokens


@torch.no_grad()
def test_the_offset_is_embedded_only_with_sampled_key_frames():
    fixed, sampled = build("fixed", hooks=["pred"]), build("sampled", hooks=["pred"])
    keys = set(sampled.state_dict()) - set(fixed.state_dict())
    assert keys == {"model.scene_offset_embed.table", "loss_hooks.pred.predictor.offset_embed.table"}
    for p, moves in ((fixed, False), (sampled, True)):
        p.eval()
        inp = p._inputs(make_batch(p.config, b=1, seed=2, with_actions=False), training=False)
        prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, p.model.first_chunk_prior(1))
        a, z = fixed_noise(p, 1)
        tau = torch.full((1,), 0.5)
        base = p.model.velocity(prefix, inp.state, z, a, tau, [2, 5, 8])[1]
        other = p.model.velocity(prefix, inp.state, z, a, tau, [1, 3, 7])[1]
        assert (not torch.allclose(base, other)) == moves


def test_each_row_query_reads_only_the_actions_run_by_its_own_offset():
    lay = PredictorLayout(2, 8, tuple(OFFSETS))
    rows = torch.tensor([[2, 5, 8], [1, 3, 4]])
    m = sampled_predictor_mask(lay, rows)
    torch.testing.assert_close(m[0], scene_predictor_mask(lay))  # a row at the fixed offsets: the fixed mask
    for b in range(2):
        for i, k in enumerate(rows[b].tolist()):
            sees = m[b][lay.query(i)][:, lay.actions]
            assert sees[:, :k].all() and not sees[:, k:].any()

    p = build(hooks=["pred"])
    predictor = p.loss_hooks["pred"].predictor
    g = torch.Generator().manual_seed(0)
    d = p.model.hidden_size
    state, s_p = torch.randn(2, 10, generator=g), torch.randn(2, p.config.n_prior_slots, d, generator=g)
    actions = torch.randn(2, 8, 4, generator=g)
    base = predictor(state, s_p, actions, offsets=rows)
    changed = actions.clone()
    changed[1, 4:] += 5.0  # after row 1's last key frame (4): none of its queries may move
    out = predictor(state, s_p, changed, offsets=rows)
    torch.testing.assert_close(out[1], base[1])
    changed[1, 3] += 1.0  # the fourth action: row 1's third key frame (offset 4) reads it
    out = predictor(state, s_p, changed, offsets=rows)
    torch.testing.assert_close(out[1, :2], base[1, :2])
    assert not torch.allclose(out[1, 2], base[1, 2])
    with pytest.raises(ValueError, match="sampled key frames"):
        predictor(state, s_p, actions)


def test_teacher_targets_follow_each_rows_own_offsets():
    cfg = tiny_config(**AUX)
    cache = synthetic_cache(cfg)
    index = torch.tensor([3, 25])
    rows = torch.tensor([[1, 2, 8], [2, 5, 7]])
    out = cache.targets(index, "scene", list(cfg.image_keys), rows)
    for b in range(2):
        shared = cache.targets(index[b : b + 1], "scene", list(cfg.image_keys), rows[b].tolist())
        torch.testing.assert_close(out[b : b + 1], shared)


def test_training_draws_offsets_per_sample_and_trains_their_embeddings():
    p = build(hooks=["pred"])
    p.train()
    p.reseed_training_noise(0)
    batch = make_batch(p.config, b=4, seed=0)
    batch["index"] = torch.tensor([3, 25, 11, 30])
    seen = {}
    hook = p.loss_hooks["pred"]
    orig = hook.prepare

    def spy(ctx):
        seen["offsets"] = ctx.key_frame_offsets.clone()
        orig(ctx)

    hook.prepare = spy
    loss, logs = p.forward(batch)
    loss.backward()
    off = seen["offsets"]
    assert off.shape == (4, 3) and (off[:, 1:] > off[:, :-1]).all()
    assert len({tuple(r) for r in off.tolist()}) > 1  # each sample its own draw
    assert torch.isfinite(loss)
    for name in ("model.scene_offset_embed.table", "loss_hooks.pred.predictor.offset_embed.table"):
        grad = dict(p.named_parameters())[name].grad
        assert grad is not None and grad.abs().sum() > 0
    p.reseed_training_noise(0)
    p.forward(batch)
    torch.testing.assert_close(seen["offsets"], off)  # keyed by (seed, call, frame index), like the noises


@torch.no_grad()
def test_an_off_grid_count_gets_the_scene_denoised_at_that_count(caplog):
    p = build().eval()
    noise = fixed_noise(p, 1)
    first = make_batch(p.config, b=1, seed=1, with_actions=False)
    p.predict_action_chunk(first, noise=noise)
    inp = p._inputs(first, training=False)
    prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, p.model.first_chunk_prior(1))
    for executed in (1, 4, 6):
        rng = torch.get_rng_state()
        with caplog.at_level(logging.WARNING):
            got = p._scene_state.peek_prior(executed)
        assert torch.equal(torch.get_rng_state(), rng)  # draws nothing: later chunks' noise is unchanged
        at = offsets_ending_at(executed, 3, 8)
        expected = p.model.sample_scene(prefix, inp.state, noise[1], at)[:, at.index(executed)]  # the chunk's own
        torch.testing.assert_close(got, expected)
    assert "nearest" not in caplog.text and "key frames" not in caplog.text
    # A count on the grid takes the joint pass's own key frame, with no second pass; an off-grid count
    # already denoised is not denoised again (a peek and the next call start from the same prior).
    got_4 = p._scene_state.peek_prior(4)
    p.model.sample_scene = None
    torch.testing.assert_close(p._scene_state.peek_prior(4), got_4)
    _, scene = p._sample(inp, p.model.first_chunk_prior(1), noise)
    torch.testing.assert_close(p._scene_state.peek_prior(5), scene[:, 1])
    p.predict_action_chunk(make_batch(p.config, b=1, seed=2, with_actions=False), noise=noise, executed_steps=8)


@torch.no_grad()
def test_fixed_key_frames_still_take_the_nearest_with_a_warning(caplog):
    p = build("fixed").eval()
    noise = fixed_noise(p, 1)
    first = make_batch(p.config, b=1, seed=1, with_actions=False)
    p.predict_action_chunk(first, noise=noise)
    _, scene = p._sample(p._inputs(first, training=False), p.model.first_chunk_prior(1), noise)
    with caplog.at_level(logging.WARNING):
        torch.testing.assert_close(p._scene_state.peek_prior(4), scene[:, 1])  # nearest to 4 is 5
    assert "misaligned prior" in caplog.text


@torch.no_grad()
def test_a_sampled_policy_reloads_and_acts_alike(tmp_path):
    p = build(hooks=["pred"]).eval()
    p.save_pretrained(tmp_path)
    q = EvoScenePolicy.from_pretrained(tmp_path).eval()
    assert q.config.key_frame_sampling == "sampled"
    noise = fixed_noise(p, 1)
    obs = [make_batch(p.config, b=1, seed=s, with_actions=False) for s in (1, 2)]
    for policy in (p, q):
        policy.reset()
        policy.predict_action_chunk(obs[0], noise=noise)
    torch.manual_seed(3)
    a = p.predict_action_chunk(obs[1], noise=noise, executed_steps=3)
    torch.manual_seed(3)
    b = q.predict_action_chunk(obs[1], noise=noise, executed_steps=3)
    torch.testing.assert_close(a, b)


@pytest.mark.parametrize("kw,match", [
    (dict(key_frame_sampling="dense"), "key_frame_sampling"),
    (dict(key_frame_sampling="sampled", train_prior_mode="stored"), "train_prior_mode"),
    (dict(key_frame_sampling="sampled", train_prior_mode="bptt"), "train_prior_mode"),
    (dict(key_frame_sampling="sampled", scene_tokens=False, prior_mode="cold"), "scene_tokens"),
])
def test_bad_key_frame_sampling_settings_are_refused(kw, match):
    with pytest.raises(EvoSceneConfigError, match=match):
        tiny_config(**kw)
