"""train_prior_mode="bptt": an unroll of W consecutive control calls whose written-back priors keep their graph,
so a later call's loss reaches the frames earlier calls saw; calls past the episode end carry no loss."""

import pytest
import torch
from helpers import make_batch, tiny_config, unroll_window
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.model.inputs import EvoSceneInputError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.memory.scene_prior_store import STORE_FILE
from lerobot_evoscene.memory.truncated_bptt import split_calls, write_back

P, H, W = 2, 4, 3


def build(**kw):
    torch.manual_seed(0)
    kw = {"train_prior_mode": "bptt", "bptt_chunks": W, "n_action_steps": P, "chunk_size": H,
          "num_key_frames": 2, **kw}
    p = EvoScenePolicy(tiny_config(**kw))
    p.train()
    return p


def test_the_dataset_is_read_as_w_calls_p_frames_apart():
    cfg = build().config
    assert cfg.observation_delta_indices == [0, P, 2 * P]
    assert cfg.action_delta_indices == list(range((W - 1) * P + H))


def test_each_call_cuts_its_own_frame_and_actions():
    cfg = build().config
    batch = unroll_window(cfg, [10, 20], [0, 1], pad_calls=(2,))
    calls = split_calls(batch, cfg)
    assert len(calls) == W
    key = cfg.image_keys[0]
    for i, (call, valid) in enumerate(calls):
        assert torch.equal(call[key], batch[key][:, i])
        assert torch.equal(call[OBS_STATE], batch[OBS_STATE][:, i])
        assert torch.equal(call[ACTION], batch[ACTION][:, i * P:i * P + H])
        assert call[ACTION].shape[1] == H and torch.equal(call["episode_index"], batch["episode_index"])
        # Past the episode end a row keeps frame t's index, so its teacher lookups stay in the dataset.
        assert call["index"].tolist() == ([10 + i * P, 20 + i * P] if i < 2 else [10, 20])
        assert valid.tolist() == [i < 2, i < 2]


def last_call_pixel_grad(p):
    """Gradient at every frame's pixels of an unroll whose last call alone is inside the episode (so any
    gradient at earlier frames came through the written-back priors), and the logs."""
    batch = unroll_window(p.config, [10, 20], [0, 0], pad_calls=(0, 1))
    batch[f"{ACTION}_is_pad"][:] = False
    key = p.config.image_keys[0]
    batch[key].requires_grad_(True)
    loss, logs = p.forward(batch)
    loss.backward()
    return batch[key].grad, logs


def test_a_later_calls_loss_reaches_the_first_frame_through_the_written_back_prior():
    grad, logs = last_call_pixel_grad(build())
    assert grad[:, 0].abs().sum() > 0  # frame t, two calls back
    assert grad[:, 1].abs().sum() > 0
    assert logs["bptt_calls"] == 1.0


def test_without_the_carried_graph_the_first_frame_gets_no_gradient(monkeypatch):
    """The same unroll with each write-back detached: the property above is the unroll's doing."""
    import lerobot_evoscene.modeling_evoscene as modeling

    real = modeling.write_back
    monkeypatch.setattr(modeling, "write_back", lambda *a: real(*a).detach())
    grad, _ = last_call_pixel_grad(build())
    assert grad[:, 0].abs().sum() == 0


def test_calls_past_the_episode_end_carry_no_loss():
    p = build()
    batch = unroll_window(p.config, [10, 20], [0, 0], pad_calls=(2,))
    other = {k: (v.clone() if torch.is_tensor(v) else v) for k, v in batch.items()}
    other[ACTION][:, P + H:] += 5.0  # actions only the padded call reads
    other[OBS_STATE][:, 2] += 3.0
    p.reseed_training_noise(7)
    a, _ = p.forward(batch)
    p.reseed_training_noise(7)
    b, _ = p.forward(other)
    torch.testing.assert_close(a, b)
    other[OBS_STATE][:, 1] += 3.0  # a call inside the episode does count
    p.reseed_training_noise(7)
    c, _ = p.forward(other)
    assert not torch.allclose(a, c)


def hand_on(p, call, prior, seed):
    """What `call`, encoded over `prior`, hands to the next call under training-noise seed `seed`."""
    inp = p._inputs(call, training=True)
    prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, prior)
    p.reseed_training_noise(seed)
    noise = p._write_back_noise(call, inp.batch_size, "cpu")
    return write_back(p.model, prefix, inp.state, noise, prior, p.handed_on_key_frame), prefix, noise


def test_the_write_back_is_one_euler_step_from_the_calls_scene_noise():
    """ẑ = ε - v_z(ε, τ=1) at the handed-on key frame, keeping the graph to the prefix."""
    p = build()
    call, _ = split_calls(unroll_window(p.config, [10, 20], [0, 0]), p.config)[0]
    prior = p.model.first_chunk_prior(2)
    handed, prefix, (a_noise, z_noise) = hand_on(p, call, prior, 3)
    assert handed.requires_grad and prefix.s_p.requires_grad
    tau = torch.ones(2)
    _, v_z = p.model.velocity(prefix, p._inputs(call, training=True).state, z_noise, a_noise, tau)
    torch.testing.assert_close(handed, (z_noise - v_z)[:, p.handed_on_key_frame])


def test_the_next_unroll_starts_from_what_the_last_one_handed_on(tmp_path):
    p = build()
    p.forward(unroll_window(p.config, [10], [0]))
    assert sorted(p._prior_store._prior) == [10, 12, 14]  # every call's hand-on, under its own frame
    _, logs = p.forward(unroll_window(p.config, [16, 30], [0, 0], seed=1))  # 16 reads 14; 30 finds nothing
    assert logs["stored_prior"] == 0.5
    p.save_pretrained(tmp_path / "train")
    again = EvoScenePolicy.from_pretrained(tmp_path / "train")
    assert (tmp_path / "train" / STORE_FILE).is_file() and len(again._prior_store) == len(p._prior_store)


def test_bad_settings_and_batches_are_refused():
    with pytest.raises(EvoSceneConfigError, match="bptt_chunks"):
        tiny_config(train_prior_mode="bptt", bptt_chunks=1)
    p = build()
    with pytest.raises(EvoSceneInputError, match="observation_delta_indices"):
        p.forward(make_batch(p.config, b=2))  # one frame, one chunk: not an unroll


def test_scene_noise_scale_zero_makes_the_write_back_independent_of_the_noise_draw():
    handed = {}
    for scale in (0.0, 1.0):
        p = build(scene_noise_scale=scale)
        call, _ = split_calls(unroll_window(p.config, [10, 20], [0, 0]), p.config)[0]
        with torch.no_grad():
            for seed in (3, 4):
                handed[scale, seed] = hand_on(p, call, p.model.first_chunk_prior(2), seed)[0]
    torch.testing.assert_close(handed[0.0, 3], handed[0.0, 4])
    assert not torch.allclose(handed[1.0, 3], handed[1.0, 4])
