"""Training memory options: gradient checkpointing recomputes the VLM and expert layers and changes neither the
loss nor the gradients; "mixed_bfloat16" keeps float32 weights, runs the VLM in bf16 and trains close to
float32 (within 1% of its loss over the first steps)."""

import pytest
import torch
from helpers import make_batch, tiny_config, unroll_window

from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

# Recomputation repeats the same float32 kernels on the same inputs: equal up to summation order in backward.
CHECKPOINT_TOL = dict(rtol=1e-5, atol=1e-6)


def twin(**overrides) -> EvoScenePolicy:
    torch.manual_seed(0)
    policy = EvoScenePolicy(tiny_config(**overrides))
    policy.train()
    return policy


def loss_and_grads(policy, batch):
    policy.zero_grad(set_to_none=True)
    loss, _ = policy.forward(batch)
    loss.backward()
    return loss.detach(), {n: p.grad.clone() for n, p in policy.named_parameters() if p.grad is not None}


def count_calls(module) -> list[int]:
    """How often `module.forward` runs (forward hooks do not fire when a checkpoint recomputes)."""
    calls, forward = [0], module.forward

    def counted(*args, **kwargs):
        calls[0] += 1
        return forward(*args, **kwargs)

    module.forward = counted
    return calls


@pytest.mark.parametrize("overrides", [{}, {"train_prior_mode": "bptt", "bptt_chunks": 2}])
def test_gradient_checkpointing_keeps_the_loss_and_the_gradients(overrides):
    plain, ckpt = twin(**overrides), twin(gradient_checkpointing=True, **overrides)
    ckpt.load_state_dict(plain.state_dict())
    vlm_calls = count_calls(ckpt.model.backbone.vlm.language_model.layers[0])
    expert_calls = count_calls(ckpt.model.expert.layers[0])
    batch = unroll_window(plain.config, [10, 20], [0, 1]) if overrides else make_batch(plain.config)
    loss_a, grads_a = loss_and_grads(plain, batch)
    ckpt.zero_grad(set_to_none=True)
    loss_b, _ = ckpt.forward(batch)
    forward_only = (vlm_calls[0], expert_calls[0])
    loss_b.backward()
    grads_b = {n: p.grad.clone() for n, p in ckpt.named_parameters() if p.grad is not None}
    torch.testing.assert_close(loss_b, loss_a, **CHECKPOINT_TOL)
    assert grads_a.keys() == grads_b.keys() and len(grads_a) > 50
    for name in grads_a:
        torch.testing.assert_close(grads_b[name], grads_a[name], **CHECKPOINT_TOL, msg=name)
    # The layers really were recomputed in the backward pass: the VLM's for every prefix pass, the expert's for
    # every call the loss reaches (an unroll's last write-back feeds no loss, so nothing recomputes it).
    assert forward_only[0] > 0 and vlm_calls[0] == 2 * forward_only[0]
    assert forward_only[1] < expert_calls[0] <= 2 * forward_only[1]
    with torch.no_grad():  # inference is unchanged: one call per layer
        ckpt.eval()
        before = (vlm_calls[0], expert_calls[0])
        ckpt.reset()
        ckpt.predict_action_chunk(make_batch(ckpt.config, with_actions=False))
        assert vlm_calls[0] - before[0] == 1


def test_mixed_bfloat16_keeps_float32_weights_and_trains_close_to_float32():
    f32, mixed = twin(), twin(dtype="mixed_bfloat16")
    mixed.load_state_dict(f32.state_dict())
    assert all(p.dtype == torch.float32 for p in mixed.parameters())  # the master weights
    seen = {}
    mixed.model.backbone.vlm.language_model.layers[0].mlp.gate_proj.register_forward_hook(
        lambda m, i, o: seen.__setitem__("dtype", o.dtype))
    opts = [torch.optim.AdamW(p.parameters(), lr=1e-3) for p in (f32, mixed)]
    losses = {"f32": [], "mixed": []}
    for step in range(4):
        batch = make_batch(f32.config, seed=step)
        for (name, policy), opt in zip((("f32", f32), ("mixed", mixed)), opts):
            opt.zero_grad()
            loss, info = policy.forward(batch)
            loss.backward()
            opt.step()
            losses[name].append(loss.item())
            assert loss.dtype == torch.float32 and torch.isfinite(loss)
    assert seen["dtype"] == torch.bfloat16  # the VLM computed in bf16
    for a, b in zip(losses["f32"], losses["mixed"]):
        assert abs(a - b) <= 0.01 * abs(a), losses  # within 1% (measured: 0.02%)
    assert all(p.dtype == torch.float32 for p in mixed.parameters())
