"""Replaying memory-task episodes in-process with a checkpoint: the tools' shared arguments and set-up.

The seeds are seed, seed+1, ... (the seeds lerobot-eval gives its episodes), so a tool's episodes are the
evaluation's own; the policy's sampling noise is seeded from the same seed, so a replay repeats.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_replay_args(p: argparse.ArgumentParser, episodes: int) -> None:
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--task", default="remember_side")
    p.add_argument("--episodes", type=int, default=episodes)
    p.add_argument("--seed", type=int, default=5000)
    p.add_argument("--events", default="", help="the env's event schedule, as --env.events")
    p.add_argument("--msaa-samples", type=int, default=0)
    p.add_argument("--policy-arg", action="append", default=[], metavar="FIELD=VALUE",
                   help="a policy config override, e.g. prior_mode=cold or memory.scene_noise_scale=0 (repeatable)")


def policy_overrides(items: list[str]) -> dict[str, str]:
    """--policy-arg FIELD=VALUE items -> {field: value}; load_replay casts each to its field's type."""
    overrides = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"--policy-arg {item!r}: write FIELD=VALUE, e.g. prior_mode=cold.")
        k, v = item.split("=", 1)
        overrides[k] = v
    return overrides


def _cast_like(current, value):
    """A command-line string as the type of the field's current value (bool, int, float; else as given)."""
    if not isinstance(value, str) or isinstance(current, str) or current is None:
        return value
    if isinstance(current, bool):
        if value.lower() not in ("true", "false", "1", "0"):
            raise SystemExit(f"--policy-arg: {value!r} is not a bool; write true or false.")
        return value.lower() in ("true", "1")
    if not isinstance(current, (int, float)):
        return value
    try:
        return type(current)(value)
    except ValueError:
        raise SystemExit(f"--policy-arg: {value!r} is not of the field's type, {type(current).__name__} "
                         f"(its value now: {current!r}).") from None


def load_replay(checkpoint: Path, task: str, seed: int, events: str = "", resolution: int = 96,
                msaa_samples: int = 0, policy_args: dict | None = None, match_policy_period: bool = False):
    """(policy, preprocessor, postprocessor, env): the checkpoint with `policy_args` set on its config, in eval
    mode, and the task's Rand env with `events`; `match_policy_period`: the task re-observes every
    n_action_steps of the policy (else at the task's default period, as lerobot-eval runs it)."""
    import gymnasium as gym
    import torch
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.configuration_evoscene import MOVED_FIELDS
    from lerobot_evoscene.envs.registration import GYM_IDS
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    config = PreTrainedConfig.from_pretrained(checkpoint)
    for field, value in (policy_args or {}).items():
        if field in MOVED_FIELDS:
            raise SystemExit(f"--policy-arg {field}: the field is {MOVED_FIELDS[field]}.{field} now.")
        *groups, leaf = field.split(".")
        owner = config
        for group in groups:
            owner = getattr(owner, group, None)
        if owner is None or not hasattr(owner, leaf):
            raise SystemExit(f"--policy-arg {field}: the checkpoint's config has no such field.")
        setattr(owner, leaf, _cast_like(getattr(owner, leaf), value))
    policy = EvoScenePolicy.from_pretrained(checkpoint, config=config)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    env = gym.make(GYM_IDS[task], resolution=resolution, randomized=True, msaa_samples=msaa_samples, events=events,
                   reobserve_steps=policy.config.n_action_steps if match_policy_period else None)
    torch.manual_seed(seed)
    return policy, pre, post, env
