"""Behaviour of the deployed path: prefix isolation, KV-cache reuse, recurrence, batch rows."""

import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config

from lerobot_evoscene.model.masks import IMAGE, LANGUAGE, OBS_SLOT, PRIOR_SLOT
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy


def build(**kw):
    torch.manual_seed(0)
    p = EvoScenePolicy(tiny_config(**kw))
    p.eval()
    return p


def prefix_of(policy, batch, prior=None):
    inp = policy._inputs(batch, training=False)
    prior = policy.model.scene_prefix.first_chunk_prior(inp.batch_size) if prior is None else prior
    return policy.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, prior)


@torch.no_grad()
def test_image_and_language_outputs_ignore_slots():
    p = build()
    batch = make_batch(p.config, with_actions=False)
    before = prefix_of(p, batch)
    p.model.scene_prefix.obs_slots.add_(torch.randn_like(p.model.scene_prefix.obs_slots))
    p.model.scene_prefix.first_prior.add_(torch.randn_like(p.model.scene_prefix.first_prior))
    after = prefix_of(p, batch)
    lay = before.layout
    for v in range(lay.num_views):
        torch.testing.assert_close(before.hidden[:, lay.span(IMAGE, v)], after.hidden[:, lay.span(IMAGE, v)])
    valid = before.valid[:, lay.span(LANGUAGE)]
    torch.testing.assert_close(before.language_hidden[valid], after.language_hidden[valid])
    assert not torch.allclose(before.s_p, after.s_p)
    assert not torch.allclose(before.s_obs, after.s_obs)


@torch.no_grad()
def test_obs_slots_ignore_prior_and_other_views():
    p = build()
    batch = make_batch(p.config, with_actions=False)
    a = prefix_of(p, batch)
    b = prefix_of(p, batch, prior=torch.randn_like(a.s_p))
    torch.testing.assert_close(a.s_obs, b.s_obs)  # no token but a prior slot sees the priors
    assert not torch.allclose(a.s_p, b.s_p)
    # One view's obs-slot group never reads another group's slots.
    p.model.scene_prefix.obs_slots[1].add_(torch.randn_like(p.model.scene_prefix.obs_slots[1]))
    c = prefix_of(p, batch)
    torch.testing.assert_close(a.s_obs[:, 0], c.s_obs[:, 0])
    assert not torch.allclose(a.s_obs[:, 1], c.s_obs[:, 1])
    assert not torch.allclose(a.s_p, c.s_p)  # ... but the prior slots gather every group


def test_prefix_runs_once_per_chunk_and_cache_matches_recompute(monkeypatch):
    p = build()
    batch = make_batch(p.config, with_actions=False)
    calls = []
    original = p.model.backbone.forward_prefix

    def counting(*a, **k):
        calls.append(1)
        return original(*a, **k)

    monkeypatch.setattr(p.model.backbone, "forward_prefix", counting)
    noise = fixed_noise(p, 2)
    inp = p._inputs(batch, training=False)
    prior = p.model.scene_prefix.first_chunk_prior(2)
    with torch.no_grad():
        cached, scene_c = p._sample(inp, prior, noise)
        assert len(calls) == 1
        calls.clear()
        ref, scene_r = p._sample(inp, prior, noise, recompute_prefix=True)
        assert len(calls) == 1 + p.config.num_inference_steps
    torch.testing.assert_close(cached, ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(scene_c, scene_r, atol=1e-5, rtol=1e-5)

    calls.clear()
    p.reset()
    for _ in range(2 * p.config.n_action_steps):
        p.select_action(batch)
    assert len(calls) == 2  # one prefix pass per chunk, none for queued steps


def run_two_chunks(policy, first_obs, second_obs):
    policy.reset()
    n = policy.config.n_action_steps
    noise = fixed_noise(policy, first_obs["observation.state"].shape[0])
    first = [policy.select_action(first_obs, noise=noise) for _ in range(n)]
    second = [policy.select_action(second_obs, noise=noise) for _ in range(n)]
    return torch.stack(first, 1), torch.stack(second, 1)


@torch.no_grad()
def test_recurrence_carries_first_observation_only_in_recurrent_mode():
    obs_a = make_batch(tiny_config(), seed=1, with_actions=False)
    obs_b = make_batch(tiny_config(), seed=2, with_actions=False)
    obs_c = make_batch(tiny_config(), seed=3, with_actions=False)
    rec = build(prior_mode="recurrent")
    first_a, second_after_a = run_two_chunks(rec, obs_a, obs_c)
    _, second_after_b = run_two_chunks(rec, obs_b, obs_c)
    assert not torch.allclose(second_after_a, second_after_b, atol=1e-6)
    assert rec.scene_prior is not None

    cold = build(prior_mode="cold")
    _, cold_a = run_two_chunks(cold, obs_a, obs_c)
    _, cold_b = run_two_chunks(cold, obs_b, obs_c)
    torch.testing.assert_close(cold_a, cold_b)
    assert cold.scene_prior is None

    # reset() restores first-chunk behaviour
    rec.reset()
    again = torch.stack([rec.select_action(obs_a, noise=fixed_noise(rec, 2)) for _ in range(rec.config.n_action_steps)], 1)
    torch.testing.assert_close(again, first_a)


@torch.no_grad()
def test_batch_rows_do_not_influence_each_other():
    p = build()
    x = make_batch(p.config, b=2, seed=4, with_actions=False)
    y = make_batch(p.config, b=2, seed=5, with_actions=False)
    mixed = {k: torch.cat([x[k][:1], y[k][1:]]) for k in x}
    noise = fixed_noise(p, 2)
    a1, s1 = run_two_chunks(p, x, x)
    a2, s2 = run_two_chunks(p, mixed, mixed)
    torch.testing.assert_close(a1[:1], a2[:1], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(s1[:1], s2[:1], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(s1[1:], s2[1:])
    del noise


@torch.no_grad()
def test_batch_size_change_without_reset_raises_and_state_stays_out_of_weights():
    p = build()
    p.select_action(make_batch(p.config, b=2, with_actions=False))
    with pytest.raises(RuntimeError, match="reset"):
        p.select_action(make_batch(p.config, b=3, with_actions=False))
    p.reset()
    p.select_action(make_batch(p.config, b=3, with_actions=False))
    keys = set(p.state_dict())
    assert not any("prior" in k and "first_prior" not in k and "prior_scale" not in k for k in keys)
    assert p.scene_prior.shape[0] == 3


def test_forward_returns_loss_and_float_terms_and_masks_padding():
    p = build()
    p.train()
    batch = make_batch(p.config, b=2)
    p.reseed_training_noise(7)
    loss, logs = p.forward(batch)
    assert loss.requires_grad and torch.isfinite(loss)
    assert {"act_fm", "scene_fm"} <= set(logs) and all(isinstance(v, float) for v in logs.values())
    # Predictions at padded action steps must not reach the loss.
    padded = dict(batch)
    padded["action_is_pad"] = batch["action_is_pad"].clone()
    padded["action_is_pad"][:, -3:] = True
    p.reseed_training_noise(7)
    l1, _ = p.forward(padded)
    original = p.model.velocity

    def corrupt_padded(*a, **k):
        v_a, v_z = original(*a, **k)
        return torch.cat([v_a[:, :-3], v_a[:, -3:] + 1000.0], dim=1), v_z

    p.model.velocity = corrupt_padded
    p.reseed_training_noise(7)
    l2, _ = p.forward(padded)
    del p.model.velocity
    torch.testing.assert_close(l1, l2)
    per_sample, _ = p.forward(batch, reduction="none")
    assert per_sample.shape == (2,)


def test_training_reduces_loss_on_a_fixed_batch():
    p = build()
    p.train()
    batch = make_batch(p.config, b=4)
    opt = torch.optim.AdamW(p.get_optim_params(), lr=3e-3)
    losses = []
    for step in range(30):
        p.reseed_training_noise(step % 3)
        loss, _ = p.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-5:]) / 5 < 0.7 * sum(losses[:5]) / 5


def test_warm_prior_training_uses_previous_frame_and_cold_first_chunk():
    p = build(train_prior_mode="warm")
    assert p.config.observation_delta_indices == [-p.config.n_action_steps, 0]
    batch = make_batch(p.config, b=2, time_steps=2)
    batch["observation.state_is_pad"] = torch.tensor([[True, False], [False, False]])
    inp = p._inputs(batch, training=True)
    prior, _, _ = p._training_prior(inp)
    cold = p.model.scene_prefix.first_chunk_prior(2)
    torch.testing.assert_close(prior[0], cold[0])  # episode start stays cold
    assert not torch.allclose(prior[1], cold[1])
    loss, _ = p.forward(batch)
    loss.backward()


def test_warm_prior_with_scene_noise_scale_zero_is_the_same_for_every_noise_draw():
    priors = {}
    for scale in (0.0, 1.0):
        p = build(train_prior_mode="warm", scene_noise_scale=scale)
        inp = p._inputs(make_batch(p.config, b=2, time_steps=2), training=True)
        for seed in (1, 2):
            p.reseed_training_noise(seed)
            priors[scale, seed] = p._training_prior(inp)[0]
    torch.testing.assert_close(priors[0.0, 1], priors[0.0, 2])
    assert not torch.allclose(priors[1.0, 1], priors[1.0, 2])


def test_scene_tokens_off_is_a_stateless_baseline():
    from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError

    with pytest.raises(EvoSceneConfigError, match="prior_mode"):
        tiny_config(scene_tokens=False)
    p = build(scene_tokens=False, prior_mode="cold")
    assert p.model.n_scene_tokens == 0
    p.train()
    loss, logs = p.forward(make_batch(p.config))
    loss.backward()
    assert logs["scene_fm"] == 0.0
    p.eval()
    assert p.select_action(make_batch(p.config, with_actions=False)).shape == (2, 4)
    assert p.scene_prior is None


def test_training_noise_follows_the_sample_not_its_batch():
    """Per-sample losses are the same whether a batch runs whole or split over two processes' halves."""
    p = build()
    p.train()
    batch = make_batch(p.config, b=4, seed=9)
    batch["index"] = torch.tensor([10, 11, 12, 13])
    p.reseed_training_noise(5)
    whole, _ = p.forward(batch, reduction="none")
    halves = []
    for rows in (slice(0, 2), slice(2, 4)):
        p.reseed_training_noise(5)  # each process starts from the same seed and call count
        part = {k: (v[rows] if torch.is_tensor(v) else v) for k, v in batch.items()}
        halves.append(p.forward(part, reduction="none")[0])
    torch.testing.assert_close(torch.cat(halves), whole, atol=1e-5, rtol=1e-5)
    p.reseed_training_noise(5)
    shuffled = {k: (v[[2, 0, 3, 1]] if torch.is_tensor(v) else v) for k, v in batch.items()}
    torch.testing.assert_close(p.forward(shuffled, reduction="none")[0], whole[[2, 0, 3, 1]], atol=1e-5, rtol=1e-5)
