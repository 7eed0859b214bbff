"""lerobot-rollout's real-time-chunking engine drives EvoScene: its own thread, queue and left-over, no hardware.

A stand-in robot publishes observations; LeRobot's RTCInferenceEngine produces the chunks in its background
thread exactly as `lerobot-rollout --inference.type=rtc` does. Every test stops by itself within its deadline.
"""

import time
from types import SimpleNamespace

import torch
from helpers import STATE_DIM, VIEWS, fixed_noise, robot_observation, tiny_config, unit_stats
from lerobot.policies.rtc.action_queue import ActionQueue
from lerobot.policies.rtc.configuration_rtc import RTCConfig
from lerobot.rollout.inference.rtc import RTCInferenceEngine, supports_rtc_inference

from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.processor_evoscene import make_evoscene_pre_post_processors

CHUNK, HORIZON, FPS = 8, 4, 10
DEADLINE_S = 90


def hw_features():
    feats = {"observation.state": {"dtype": "float32", "shape": (STATE_DIM,),
                                   "names": [f"s{i}" for i in range(STATE_DIM)]}}
    for v in VIEWS:
        feats[f"observation.images.{v}"] = {"dtype": "image", "shape": (32, 32, 3), "names": ["h", "w", "c"]}
    return feats


def build(prior_mode="recurrent"):
    torch.manual_seed(0)
    policy = EvoScenePolicy(tiny_config(chunk_size=CHUNK, n_action_steps=CHUNK, key_frame_offsets=[2, 5, 8],
                                        prior_mode=prior_mode))
    policy.config.rtc_config = RTCConfig(execution_horizon=HORIZON)  # what lerobot-rollout does for --inference.type=rtc
    policy.init_rtc_processor()
    policy.eval()
    stats = unit_stats()
    pre, post = make_evoscene_pre_post_processors(policy.config, dataset_stats=stats)
    return policy, pre, post


def drive(policy, pre, post, chunks: int, first_obs_seed: int = 1, reset_after: int | None = None):
    """Run the engine until it has produced `chunks` chunks; return what each call saw."""
    noise = fixed_noise(policy, 1)
    policy._noise = lambda b, device: noise  # the same noise for every chunk: only the prior and inputs differ
    calls, left_overs, scenes = [], [], []
    state = policy._scene_state
    begin, commit, get_left_over = state.begin, state.commit, ActionQueue.get_left_over

    def spy_begin(*a, **k):
        ticket = begin(*a, **k)
        calls.append(ticket)
        return ticket

    def spy_left_over(queue):
        out = get_left_over(queue)
        left_overs.append(None if out is None else len(out))
        return out

    def spy_commit(ticket, scene, actions, *rest):
        scenes.append(scene)
        return commit(ticket, scene, actions, *rest)

    state.begin, state.commit = spy_begin, spy_commit
    ActionQueue.get_left_over = spy_left_over
    engine = RTCInferenceEngine(policy, pre, post, SimpleNamespace(robot_type="stand_in"), policy.config.rtc_config,
                                hw_features(), task="reach the marker", fps=FPS, device="cpu", rtc_queue_threshold=4)
    executed, episode_reset = 0, False
    try:
        engine.start()
        engine.resume()
        deadline = time.monotonic() + DEADLINE_S
        while len(calls) < chunks and time.monotonic() < deadline and not engine.failed:
            if reset_after is not None and len(calls) >= reset_after and not episode_reset:
                engine.pause()
                while engine._action_queue.qsize():  # let the in-flight chunk land, as an episode end would
                    engine.get_action(None)
                engine.reset()
                episode_reset = True
                engine.resume()
            # The first chunk sees the episode's first observation; every later one the same second one.
            engine.notify_observation(robot_observation(first_obs_seed if not calls else 99))
            if engine.get_action(None) is not None:
                executed += 1
            time.sleep(1.0 / FPS)
    finally:
        engine.stop()
        ActionQueue.get_left_over = get_left_over
    assert not engine.failed, "the RTC thread stopped on an error (see the log)"
    assert len(calls) >= chunks, f"only {len(calls)} chunks in {DEADLINE_S} s"
    return SimpleNamespace(calls=calls, left_overs=left_overs, scenes=scenes, executed=executed)


def test_evoscene_is_accepted_by_lerobots_rtc_engine():
    policy, _, _ = build()
    assert supports_rtc_inference(policy)


def test_three_chunks_advance_the_prior_by_the_executed_count():
    policy, pre, post = build()
    run = drive(policy, pre, post, chunks=3)
    calls = run.calls
    assert calls[0].prior is None and calls[0].executed_steps is None  # first chunk: cold prior
    for k in (1, 2):
        ticket, raw = calls[k], run.left_overs[k]
        # The prior is the previous chunk's scene after exactly the actions LeRobot's queue no longer holds.
        assert ticket.executed_steps == (CHUNK - raw if raw else CHUNK)
        idx = policy._scene_state.key_frame_index(ticket.executed_steps)
        torch.testing.assert_close(ticket.prior, run.scenes[k - 1][:, idx])
    assert run.executed > 0


def test_recurrent_prior_depends_on_the_first_observation_and_cold_does_not():
    def two_chunks(mode, seed):
        policy, pre, post = build(mode)
        return drive(policy, pre, post, chunks=2, first_obs_seed=seed)

    a, b = two_chunks("recurrent", 1), two_chunks("recurrent", 2)
    # The first chunk's scene differs with the first observation at every key frame, and the second chunk
    # starts from it (the key frame its executed count names).
    assert all(not torch.allclose(a.scenes[0][:, i], b.scenes[0][:, i]) for i in range(3))
    for run in (a, b):
        idx = [2, 5, 8].index(min([2, 5, 8], key=lambda o: abs(o - run.calls[1].executed_steps)))
        torch.testing.assert_close(run.calls[1].prior, run.scenes[0][:, idx])
    for seed in (1, 2):
        cold = two_chunks("cold", seed)
        # cold: nothing is carried, so the second chunk starts from the learned prior whatever was seen
        assert cold.calls[1].prior is None and cold.scenes[0] is None


def test_engine_reset_between_episodes_clears_the_prior():
    policy, pre, post = build()
    calls = drive(policy, pre, post, chunks=4, reset_after=2).calls
    assert calls[1].prior is not None
    # After engine.reset() (a new episode), the next chunk starts from the cold prior again.
    assert any(t.prior is None for t in calls[2:])
