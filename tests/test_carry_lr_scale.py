"""carry_lr_scale: the gated carry and the scene-to-state route get their own learning rate (a second optimizer
group built from the policy's training preset); every other parameter keeps the preset's, and the default keeps
the single flat group."""

import pytest
import torch
from helpers import tiny_config, unroll_window

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.modeling_evoscene import FIXED_INIT_PREFIXES, EvoScenePolicy

CARRIED = dict(scene_to_state=True, prior_carry="gated", train_prior_mode="bptt", bptt_chunks=3,
               n_action_steps=2, chunk_size=4, num_key_frames=2)


def build(**kw):
    torch.manual_seed(0)
    return EvoScenePolicy(tiny_config(**{**CARRIED, **kw}))


def carry_names(p):
    return {n for n, q in p.named_parameters() if q.requires_grad and n.startswith(FIXED_INIT_PREFIXES)}


def test_the_default_keeps_one_flat_group():
    p = build()
    params = p.get_optim_params()
    assert all(torch.is_tensor(q) for q in params)
    assert {id(q) for q in params} == {id(q) for q in p.parameters() if q.requires_grad}


def test_the_scaled_group_holds_exactly_the_gate_and_the_route():
    p = build(carry_lr_scale=20.0)
    rest, carry = p.get_optim_params()
    by_id = {id(q): n for n, q in p.named_parameters()}
    assert {by_id[id(q)] for q in carry["params"]} == carry_names(p)
    assert {n.split(".")[1] for n in carry_names(p)} == {"prior_carry", "scene_to_state"}
    assert carry["lr"] == pytest.approx(p.config.optimizer_lr * 20.0)
    assert "lr" not in rest  # the preset's own
    together = [id(q) for q in rest["params"]] + [id(q) for q in carry["params"]]
    assert sorted(together) == sorted(id(q) for q in p.parameters() if q.requires_grad)


def first_step_moves(scale):
    """How far one AdamW step of the preset moves the carry's parameters and the rest (largest change)."""
    p = build(carry_lr_scale=scale).train()
    before = {n: q.detach().clone() for n, q in p.named_parameters()}
    opt = p.config.get_optimizer_preset().build(p.get_optim_params())
    loss, _ = p.forward(unroll_window(p.config, [10, 20], [0, 0]))
    loss.backward()
    opt.step()
    carry = carry_names(p)
    moved = {n: (q.detach() - before[n]).abs().max().item() for n, q in p.named_parameters()}
    return (max(v for n, v in moved.items() if n in carry),
            max(v for n, v in moved.items() if n not in carry))


def test_one_step_moves_the_carry_by_the_scaled_rate_and_the_rest_by_the_preset_rate():
    # Adam's first step moves each parameter with a gradient by about lr (g / |g|), whatever the gradient's size.
    lr = tiny_config().optimizer_lr
    carry_1, rest_1 = first_step_moves(1.0)
    carry_20, rest_20 = first_step_moves(20.0)
    assert carry_1 == pytest.approx(lr, rel=0.05)
    assert carry_20 == pytest.approx(20 * lr, rel=0.05)
    assert rest_20 == pytest.approx(rest_1, rel=1e-4)


@pytest.mark.parametrize("overrides, words", [
    (dict(carry_lr_scale=0.0), "must be positive"),
    (dict(carry_lr_scale=5.0, scene_to_state=False, prior_carry="replace"), "none is built"),
])
def test_refusals_say_what_to_set(overrides, words):
    with pytest.raises(EvoSceneConfigError, match=words):
        tiny_config(**{**CARRIED, **overrides})
