"""The stateful chunk contract: which key frame becomes the prior, on every LeRobot path, and what may not leak."""

import threading

import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config
from lerobot.policies.rtc.configuration_rtc import RTCConfig

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

# chunk 8, key frames at 2, 5, 8: a re-observation after 5 actions has its own key frame, after 4 it has none.
OFFSETS = [2, 5, 8]


def build(**kw):
    torch.manual_seed(0)
    cfg = dict(chunk_size=8, n_action_steps=8, key_frame_offsets=OFFSETS)
    cfg.update(kw)
    p = EvoScenePolicy(tiny_config(**cfg))
    p.eval()
    return p


def obs(policy, seed, b=1):
    return make_batch(policy.config, b=b, seed=seed, with_actions=False)


@torch.no_grad()
def chunk_from_prior(policy, batch, prior, noise):
    return policy._sample(policy._inputs(batch, training=False), prior, noise)


@torch.no_grad()
def test_executed_count_picks_the_key_frame_that_becomes_the_prior():
    p = build()
    noise = fixed_noise(p, 1)
    first, second = obs(p, 1), obs(p, 2)
    p.predict_action_chunk(first, noise=noise)
    _, scene = chunk_from_prior(p, first, p.model.scene_prefix.first_chunk_prior(1), noise)
    for i, k in enumerate(OFFSETS):
        torch.testing.assert_close(p._scene_state.peek_prior(k), scene[:, i])
    chunks = {}
    for i, k in enumerate(OFFSETS):
        p.reset()
        p.predict_action_chunk(first, noise=noise)
        chunks[k] = p.predict_action_chunk(second, noise=noise, executed_steps=k)
        expected, _ = chunk_from_prior(p, second, scene[:, i], noise)
        torch.testing.assert_close(chunks[k], expected)
    assert not torch.allclose(chunks[2], chunks[5]) and not torch.allclose(chunks[5], chunks[8])


@torch.no_grad()
def test_select_action_is_predict_action_chunk_with_n_action_steps_executed():
    p = build(n_action_steps=5)
    noise = fixed_noise(p, 1)
    first, second = obs(p, 1), obs(p, 2)
    stepped = [p.select_action(first, noise=noise) for _ in range(5)] + [p.select_action(second, noise=noise)]
    p.reset()
    p.predict_action_chunk(first, noise=noise)
    explicit = p.predict_action_chunk(second, noise=noise, executed_steps=5)
    torch.testing.assert_close(stepped[-1], explicit[:, 0])


@torch.no_grad()
def test_rtc_left_over_gives_the_executed_count():
    """LeRobot's RTC engine passes the unexecuted tail of the last chunk, cut or zero-padded to its horizon."""
    p = build()
    noise = fixed_noise(p, 1)
    first, second = obs(p, 1), obs(p, 2)
    horizon = 4
    for j in (2, 5, 6):  # 6: only two actions left, zero-padded to the horizon; it is no key frame (nearest 5)
        p.reset()
        last = p.predict_action_chunk(first, noise=noise)[0]
        left = torch.zeros(horizon, last.shape[1])
        tail = last[j:j + horizon]
        left[: len(tail)] = tail
        via_left_over = p.predict_action_chunk(second, noise=noise, prev_chunk_left_over=left)
        p.reset()
        p.predict_action_chunk(first, noise=noise)
        explicit = p.predict_action_chunk(second, noise=noise, executed_steps=j)
        torch.testing.assert_close(via_left_over, explicit)
    # An empty left-over (the queue ran dry) means the whole chunk ran.
    p.reset()
    p.predict_action_chunk(first, noise=noise)
    dry = p.predict_action_chunk(second, noise=noise, prev_chunk_left_over=torch.zeros(horizon, 4))
    p.reset()
    p.predict_action_chunk(first, noise=noise)
    torch.testing.assert_close(dry, p.predict_action_chunk(second, noise=noise, executed_steps=8))


@torch.no_grad()
def test_calls_that_do_not_fit_get_clear_errors():
    p = build()
    p.predict_action_chunk(obs(p, 1))
    for bad in (0, 9):
        with pytest.raises(ValueError, match="between 1 and 8"):
            p.predict_action_chunk(obs(p, 2), executed_steps=bad)
    with pytest.raises(RuntimeError, match="reset"):
        p.predict_action_chunk(obs(p, 2, b=2), executed_steps=8)
    p.reset()
    assert p.predict_action_chunk(obs(p, 2, b=2)).shape[0] == 2


@torch.no_grad()
def test_cold_mode_carries_nothing_and_reset_clears_the_prior():
    cold = build(prior_mode="cold")
    noise = fixed_noise(cold, 1)
    cold.predict_action_chunk(obs(cold, 1), noise=noise)
    after_1 = cold.predict_action_chunk(obs(cold, 3), noise=noise, executed_steps=5)
    cold.reset()
    cold.predict_action_chunk(obs(cold, 2), noise=noise)
    after_2 = cold.predict_action_chunk(obs(cold, 3), noise=noise, executed_steps=5)
    torch.testing.assert_close(after_1, after_2)
    assert cold.scene_prior is None

    rec = build()
    fresh = rec.predict_action_chunk(obs(rec, 3), noise=noise)
    rec.predict_action_chunk(obs(rec, 1), noise=noise)
    assert rec.scene_prior is not None
    rec.reset()
    assert rec.scene_prior is None
    torch.testing.assert_close(rec.predict_action_chunk(obs(rec, 3), noise=noise), fresh)


@torch.no_grad()
def test_a_reset_during_inference_keeps_the_old_episode_out_of_the_new_one(monkeypatch):
    """lerobot-rollout's RTC thread may be mid-chunk when the main thread resets for a new episode."""
    p = build()
    noise = fixed_noise(p, 1)
    started, release = threading.Event(), threading.Event()
    original = p.model.sample

    def slow_sample(*a, **k):
        started.set()
        release.wait(timeout=30)
        return original(*a, **k)

    monkeypatch.setattr(p.model, "sample", slow_sample)
    worker = threading.Thread(target=lambda: p.predict_action_chunk(obs(p, 1), noise=noise), daemon=True)
    worker.start()
    assert started.wait(timeout=30)
    p.reset()  # main thread: new episode while the chunk of the old one is still being denoised
    release.set()
    worker.join(timeout=60)
    assert not worker.is_alive()
    assert p.scene_prior is None  # the old episode's chunk was dropped
    monkeypatch.setattr(p.model, "sample", original)
    cold_start = p.predict_action_chunk(obs(p, 2), noise=noise)
    p.reset()
    torch.testing.assert_close(cold_start, p.predict_action_chunk(obs(p, 2), noise=noise))


@torch.no_grad()
def test_rtc_guidance_pulls_the_delayed_actions_towards_the_left_over():
    p = build(rtc_config=RTCConfig(execution_horizon=6, max_guidance_weight=10.0))
    assert p.supports_rtc() and p.rtc_processor is not None
    noise = fixed_noise(p, 1)
    first, second = obs(p, 1), obs(p, 2)
    last = p.predict_action_chunk(first, noise=noise)[0]
    left = last[2:8]
    guided = p.predict_action_chunk(second, noise=noise, inference_delay=3, prev_chunk_left_over=left)[0]
    p.reset()
    p.predict_action_chunk(first, noise=noise)
    free = p.predict_action_chunk(second, noise=noise, executed_steps=2)[0]  # same prior, no guidance
    err_guided = (guided[:3] - left[:3]).abs().mean()
    err_free = (free[:3] - left[:3]).abs().mean()
    assert err_guided < 0.5 * err_free
    # Scene tokens do not attend to actions, so the guided chunk hands on the same next prior.
    guided_prior = p._scene_state.peek_prior(5)
    p.reset()
    p.predict_action_chunk(first, noise=noise)
    p.predict_action_chunk(second, noise=noise, executed_steps=2)
    torch.testing.assert_close(p._scene_state.peek_prior(5), guided_prior, rtol=0, atol=0)
    with torch.inference_mode(), pytest.raises(RuntimeError, match="no_grad"):
        p.predict_action_chunk(second, noise=noise, inference_delay=3, prev_chunk_left_over=left)
    # Without a left-over (the first chunk of an episode) nothing is guided.
    p.reset()
    q = build()
    torch.testing.assert_close(p.predict_action_chunk(first, noise=noise), q.predict_action_chunk(first, noise=noise))


@pytest.mark.slow
@torch.no_grad()
def test_torch_compiled_predict_action_chunk_keeps_the_contract():
    """lerobot-rollout may wrap predict_action_chunk in torch.compile; the prior must still advance."""
    p, q = build(), build()
    noise = fixed_noise(p, 1)
    compiled = torch.compile(q.predict_action_chunk, backend="eager")
    for seed, executed in ((1, None), (2, 5), (3, 2)):
        kw = {} if executed is None else {"executed_steps": executed}
        torch.testing.assert_close(compiled(obs(q, seed), noise=noise, **kw),
                                   p.predict_action_chunk(obs(p, seed), noise=noise, **kw))
    torch.testing.assert_close(q.scene_prior, p.scene_prior)


def test_last_chunk_reports_how_far_the_observation_moved_the_prior():
    from lerobot_evoscene.model.scene_prefix import standardize

    policy = build()
    first, second = obs(policy, 1, b=2), obs(policy, 2, b=2)
    with torch.no_grad():
        policy.predict_action_chunk(first, noise=fixed_noise(policy, 2))
        assert policy.last_chunk_info["prior_mismatch"] is None  # a cold start has no prior to disagree with
        prior = policy.scene_prior.clone()
        policy.predict_action_chunk(second, noise=fixed_noise(policy, 2))
        inp = policy._inputs(second, training=False)
        s_p = policy.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, prior).s_p
    mismatch = policy.last_chunk_info["prior_mismatch"]
    assert mismatch.shape == (2,) and (mismatch > 0).all()
    torch.testing.assert_close(mismatch, ((standardize(s_p) - prior) ** 2).mean(dim=(1, 2)))
    assert policy.last_chunk_info["executed_steps"] == policy.config.n_action_steps
    policy.reset()
    assert policy.last_chunk_info["prior_mismatch"] is None


@torch.no_grad()
def test_scene_noise_scale_zero_makes_the_written_back_prior_a_function_of_the_observation():
    """With scene_noise_scale=0 the carried prior no longer depends on the noise draw; the actions still do, and
    the default keeps the paper's draw (priors differ between draws)."""
    for scale, same_prior in ((0.0, True), (1.0, False)):
        p = build(n_action_steps=5, scene_noise_scale=scale)
        priors, actions = [], []
        for seed in (1, 2):
            p.reset()
            torch.manual_seed(seed)
            actions.append(p.predict_action_chunk(obs(p, 1)))
            priors.append(p.scene_prior.clone())
        assert torch.equal(priors[0], priors[1]) is same_prior
        assert not torch.allclose(actions[0], actions[1])
    with pytest.raises(EvoSceneConfigError, match="scene_noise_scale"):
        tiny_config(scene_noise_scale=-1.0)


@torch.no_grad()
def test_action_noise_scale_zero_makes_the_chunk_a_function_of_the_observation():
    """With action_noise_scale=0 two noise draws give the same chunk (integrated from the noise's mean); the
    default keeps the paper's draw (chunks differ between draws)."""
    for scale, same_chunk in ((0.0, True), (1.0, False)):
        p = build(n_action_steps=5, action_noise_scale=scale, scene_noise_scale=0.0)
        actions = []
        for seed in (1, 2):
            p.reset()
            torch.manual_seed(seed)
            actions.append(p.predict_action_chunk(obs(p, 1)))
        assert torch.equal(actions[0], actions[1]) is same_chunk
    with pytest.raises(EvoSceneConfigError, match="action_noise_scale"):
        tiny_config(action_noise_scale=-0.5)
