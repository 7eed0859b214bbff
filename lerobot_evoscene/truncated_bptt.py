"""Truncated backprop through time over the recurrent scene prior (`train_prior_mode="bptt"`).

One training sample is W = `bptt_chunks` consecutive control calls of one episode, at frames t, t+P, ...,
t+(W-1)P (P = n_action_steps). Each call has the usual loss (action and scene flow matching, loss hooks), and
the prior of call i+1 is call i's write-back ẑ^(k_K), integrated from noise with its graph kept. So the action
loss of a decision call reaches the prefix that saw the cue calls earlier, which is what the cold and stored
modes cannot reward: keeping what the camera no longer shows.

The write-back's gradient (`bptt_write_back`):
  - "one_step": a single Euler step from pure noise, ẑ = ε - v_z(ε, τ=1): one extra expert pass per call;
  - "euler": all num_inference_steps steps of the deployed integration, each with its graph;
  - "deployed": the same integration without a graph. No gradient crosses calls; each call trains from the
    prior the deployed chain hands it, so a prefix learns what to keep from priors that dark calls wrote.
The prefix pass is shared with the call's loss either way. The unroll's first call starts from the scene the
previous unroll of that episode handed on (a ScenePriorStore, one pass stale, no gradient; cold at the episode
start), so the carried chain is not cut at W calls. Calls past the episode end carry no loss, and
`bptt_decision_weight` scales a memory task's decision call against the rest (data/decision_calls.py).
"""

from __future__ import annotations

from contextlib import nullcontext

import torch
from lerobot.utils.constants import ACTION, OBS_STATE
from torch import Tensor

from lerobot_evoscene.model.flow_matching import euler_integrate
from lerobot_evoscene.model.inputs import EvoSceneInputError


def split_calls(batch: dict, config) -> list[tuple[dict, Tensor]]:
    """A windowed batch -> per control call (its batch, as one call's training batch; (B,) bool rows inside the
    episode). Observations carry a time axis of W frames, actions (W-1)P + chunk_size steps."""
    w, p, h = config.bptt_chunks, config.warm_prior_period, config.chunk_size
    state = batch.get(OBS_STATE)
    actions = batch.get(ACTION)
    if not (torch.is_tensor(state) and state.ndim == 3 and state.shape[1] == w
            and torch.is_tensor(actions) and actions.shape[1] == (w - 1) * p + h):
        raise EvoSceneInputError(
            f"train_prior_mode=\"bptt\" reads {w} frames P={p} apart and {(w - 1) * p + h} actions per sample; got "
            f"`{OBS_STATE}` {tuple(getattr(state, 'shape', ()))} and `{ACTION}` "
            f"{tuple(getattr(actions, 'shape', ()))}. Train with lerobot-train on a LeRobotDataset, which reads the "
            "policy's observation_delta_indices and action_delta_indices."
        )
    index = batch.get("index")
    if not torch.is_tensor(index):
        raise EvoSceneInputError("train_prior_mode=\"bptt\" needs the dataset's global frame `index` in the batch.")
    index = index.reshape(-1)
    b = state.shape[0]
    state_pad = batch.get(f"{OBS_STATE}_is_pad")
    action_pad = batch.get(f"{ACTION}_is_pad")
    windowed = {k for k in config.input_features if torch.is_tensor(batch.get(k)) and batch[k].ndim >= 3}
    calls = []
    for i in range(w):
        valid = (~state_pad[:, i].bool() if torch.is_tensor(state_pad)
                 else torch.ones(b, dtype=torch.bool, device=state.device))
        call = {k: v for k, v in batch.items() if k not in windowed and not k.endswith("_is_pad")}
        call.update({k: batch[k][:, i] for k in windowed})
        cut = slice(i * p, i * p + h)
        call[ACTION] = actions[:, cut]
        if torch.is_tensor(action_pad):
            call[f"{ACTION}_is_pad"] = action_pad[:, cut]
        # Rows past the episode end keep frame t's index: their teacher lookups stay inside the dataset.
        call["index"] = torch.where(valid.to(index.device), index + i * p, index)
        calls.append((call, valid))
    return calls


def write_back(policy, prefix, inp, call: dict, prior: Tensor | None = None) -> Tensor:
    """(B, N_prior, D) prior this call hands to the next, with its graph: ẑ at the key frame P actions on,
    carried from `prior` (the one the call started from) by `prior_carry`."""
    cfg = policy.config
    b, device = inp.batch_size, inp.state.device
    a_noise, z_noise = policy._write_back_noise(call, b, device)
    steps = 1 if cfg.bptt_write_back == "one_step" else cfg.num_inference_steps

    def velocity(a, z, tau):
        return policy.model.velocity(prefix, inp.state, z, a, tau)

    with torch.no_grad() if cfg.bptt_write_back == "deployed" else nullcontext():
        _, scene = euler_integrate(velocity, a_noise, z_noise, steps)
        return policy.model.carry(prior, scene[:, policy.handed_on_key_frame])


def _decision_calls(policy):
    """The dataset's decision calls when the unroll weights them (`bptt_decision_weight` != 1), else None."""
    if policy.config.bptt_decision_weight == 1.0:
        return None
    if policy._decision_calls is None:
        raise EvoSceneInputError(
            f"`bptt_decision_weight`={policy.config.bptt_decision_weight} needs the training dataset's event "
            "records, but the policy was built without its metadata; lerobot-train passes it "
            "(make_policy(cfg, ds_meta=...)). To train without, set bptt_decision_weight=1.0."
        )
    return policy._decision_calls


def unrolled_loss(policy, batch: dict) -> tuple[Tensor, dict]:
    """(B,) loss averaged over each sample's calls inside its episode (the decision call weighted by
    `bptt_decision_weight`), and the logs."""
    cfg = policy.config
    calls = split_calls(batch, cfg)
    inp = policy._inputs(calls[0][0], training=True)
    b = inp.batch_size
    index, episode = policy._frame_keys(calls[0][0], b)
    prior, hit = policy._prior_store.lookup(index, episode, cfg.warm_prior_period, policy.model.first_chunk_prior(b))
    decisions = _decision_calls(policy)
    total = weight = 0.0
    decided = torch.zeros(b, dtype=torch.bool, device=index.device)
    logs: dict[str, float] = {}
    for i, (call, valid) in enumerate(calls):
        if i:
            inp = policy._inputs(call, training=True)
        per_sample, call_logs, prefix, _ = policy.chunk_loss(call, inp, prior)
        keep = valid.to(per_sample.device, per_sample.dtype)
        if decisions is not None:
            at = decisions.at(episode, call["index"], cfg.warm_prior_period) & valid
            keep = keep * torch.where(at, cfg.bptt_decision_weight, 1.0).to(keep)
            decided |= at
        total, weight = total + per_sample * keep, weight + keep
        for k, v in call_logs.items():
            logs[k] = logs.get(k, 0.0) + v / len(calls)
        last = i == len(calls) - 1
        with torch.no_grad() if last else nullcontext():  # the last write-back only feeds the store
            handed = write_back(policy, prefix, inp, call, prior)
        if policy.training:
            policy._prior_store.write(call["index"][valid], episode[valid], handed[valid])
        prior = handed
    logs["stored_prior"] = hit.float().mean().item()
    logs["bptt_calls"] = float(sum(valid.float() for _, valid in calls).mean().item())  # calls in the episode
    if decisions is not None:
        logs["decision_calls"] = decided.float().mean().item()
    return total / torch.where(weight > 0, weight, torch.ones_like(weight)), logs  # all-padded samples: 0
