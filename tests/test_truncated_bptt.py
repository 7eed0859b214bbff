"""train_prior_mode="bptt": an unroll of W consecutive control calls whose written-back priors keep their graph,
so a later call's loss reaches the frames earlier calls saw; calls past the episode end carry no loss."""

import pytest
import torch
from helpers import make_batch, tiny_config, unroll_window
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.model.inputs import EvoSceneInputError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
from lerobot_evoscene.scene_prior_store import STORE_FILE
from lerobot_evoscene.truncated_bptt import split_calls, write_back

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
    for write in ("one_step", "euler"):
        grad, logs = last_call_pixel_grad(build(bptt_write_back=write))
        assert grad[:, 0].abs().sum() > 0, write  # frame t, two calls back
        assert grad[:, 1].abs().sum() > 0, write
        assert logs["bptt_calls"] == 1.0


def test_without_the_carried_graph_the_first_frame_gets_no_gradient(monkeypatch):
    """The same unroll with each write-back detached: the property above is the unroll's doing."""
    import lerobot_evoscene.truncated_bptt as bptt

    real = bptt.write_back
    monkeypatch.setattr(bptt, "write_back", lambda *a: real(*a).detach())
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


@pytest.mark.parametrize("write_back_mode", ["euler", "deployed"])
def test_integrating_write_backs_are_the_deployed_prior(write_back_mode):
    p = build(bptt_write_back=write_back_mode)
    batch = unroll_window(p.config, [10, 20], [0, 0])
    call, _ = split_calls(batch, p.config)[0]
    inp = p._inputs(call, training=True)
    prior = p.model.first_chunk_prior(2)
    with torch.no_grad():
        prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, prior)
        p.reseed_training_noise(3)
        handed = write_back(p, prefix, inp, call)
        p.reseed_training_noise(3)
        _, a_noise, z_noise, _, _ = p._draw_training_noise(call, 2, "cpu", p.model.num_scene_frames)
        _, scene = p._sample(inp, prior, noise=(a_noise, z_noise))
    torch.testing.assert_close(handed, scene[:, p.handed_on_key_frame])


def test_deployed_write_back_carries_no_gradient():
    """"deployed": each call trains from the deployed chain's prior, and no loss reaches an earlier frame."""
    p = build(bptt_write_back="deployed")
    grad, _ = last_call_pixel_grad(p)
    assert grad[:, 0].abs().sum() == 0 and grad[:, 1].abs().sum() == 0 and grad[:, 2].abs().sum() > 0
    call, _ = split_calls(unroll_window(p.config, [10, 20], [0, 0]), p.config)[0]
    inp = p._inputs(call, training=True)
    prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, p.model.first_chunk_prior(2))
    assert prefix.s_p.requires_grad and not write_back(p, prefix, inp, call).requires_grad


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
    with pytest.raises(EvoSceneConfigError, match="bptt_write_back"):
        tiny_config(train_prior_mode="bptt", bptt_write_back="exact")
    p = build()
    with pytest.raises(EvoSceneInputError, match="observation_delta_indices"):
        p.forward(make_batch(p.config, b=2))  # one frame, one chunk: not an unroll


@pytest.mark.parametrize("write_back_mode", ["one_step", "euler"])
def test_scene_noise_scale_zero_makes_the_write_back_independent_of_the_noise_draw(write_back_mode):
    handed = {}
    for scale in (0.0, 1.0):
        p = build(bptt_write_back=write_back_mode, scene_noise_scale=scale)
        batch = unroll_window(p.config, [10, 20], [0, 0])
        call, _ = split_calls(batch, p.config)[0]
        inp = p._inputs(call, training=True)
        with torch.no_grad():
            prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, p.model.first_chunk_prior(2))
            for seed in (3, 4):
                p.reseed_training_noise(seed)
                handed[scale, seed] = write_back(p, prefix, inp, call)
    torch.testing.assert_close(handed[0.0, 3], handed[0.0, 4])
    assert not torch.allclose(handed[1.0, 3], handed[1.0, 4])


def test_the_decision_call_weighs_its_loss_by_bptt_decision_weight(monkeypatch):
    """Row 0's second call (frame 12) is its episode's decision call; row 1's episode has none; row 2's decision
    call falls past its episode end. The sample's loss is the weighted mean of its calls' losses."""
    from lerobot_evoscene.data.decision_calls import DecisionCalls

    weight = 5.0
    p = build(bptt_decision_weight=weight)
    p._decision_calls = DecisionCalls({0: 12, 2: 34})
    per_call = []
    real = p.chunk_loss

    def recorded(*a, **k):
        out = real(*a, **k)
        per_call.append(out[0].detach())
        return out

    monkeypatch.setattr(p, "chunk_loss", recorded)
    batch = unroll_window(p.config, [10, 20, 30], [0, 1, 2])
    batch[f"{OBS_STATE}_is_pad"][2, 2] = True  # row 2's frame 34 is past its episode's end
    loss, logs = p.forward(batch, reduction="none")
    calls = torch.stack(per_call, dim=1)  # (B, W)
    expected = torch.stack([
        (calls[0, 0] + weight * calls[0, 1] + calls[0, 2]) / (2 + weight),
        calls[1].mean(),
        calls[2, :2].mean(),
    ])
    torch.testing.assert_close(loss.detach(), expected)
    assert logs["decision_calls"] == pytest.approx(1 / 3)


def test_decision_weighting_needs_an_unroll_and_the_datasets_records():
    with pytest.raises(EvoSceneConfigError, match="does not unroll"):
        tiny_config(train_prior_mode="cold", bptt_decision_weight=4.0)
    with pytest.raises(EvoSceneConfigError, match="must be > 0"):
        tiny_config(train_prior_mode="bptt", bptt_decision_weight=0.0)
    p = build(bptt_decision_weight=4.0)  # no dataset_meta: nothing says where the decisions are
    with pytest.raises(EvoSceneInputError, match="without its metadata"):
        p.forward(unroll_window(p.config, [10], [0]))
