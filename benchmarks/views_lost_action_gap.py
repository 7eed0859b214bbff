"""Does the carried prior reach the actions where the views are lost? The action gap on view-less calls only.

    python benchmarks/views_lost_action_gap.py --checkpoint CKPT --task uncovered_reach \
        --events drop_views@cue --episodes 20 --out benchmarks/results/views_lost/action_gap.json

Episodes are replayed in-process (seeds from `--seed`, as lerobot-eval seeds them) with the env's `--events`
(the camera-failure test: every view black from the cue's end). At every call that plans from a carried prior,
the same chunk is denoised from that prior and from the cold (first-chunk) prior with one shared noise
(`tools.diagnostics.action_gap`: mean |difference| over mean |action|), and the call is counted as view-less
when every view it sees is black. The policy acts on the carried prior, as deployed. Below 5% on the view-less
calls, the prior does not reach the actions where only it can say what to do.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from memory_replay import add_replay_args, load_replay, policy_overrides  # noqa: E402

from lerobot_evoscene.tools.result_file import write_json  # noqa: E402

THRESHOLD = 0.05  # the gap under which the carried prior is taken not to reach the actions


def summary(gaps: list[float]) -> dict:
    if not gaps:
        return {"calls": 0, "action_gap_mean": None, "action_gap_median": None}
    return {"calls": len(gaps), "action_gap_mean": round(statistics.mean(gaps), 4),
            "action_gap_median": round(statistics.median(gaps), 4)}


def measure(a) -> dict:
    import torch

    from lerobot_evoscene.tools.diagnostics import action_gap, policy_batch

    policy, pre, post, env = load_replay(a.checkpoint, a.task, a.seed, a.events, msaa_samples=a.msaa_samples,
                                         policy_args=policy_overrides(a.policy_arg))
    gaps = {"view_less": [], "seeing": []}
    for ep in range(a.episodes):
        obs, _ = env.reset(seed=a.seed + ep)
        policy.reset()
        for _ in range(env.unwrapped._max_episode_steps):
            batch = policy_batch(pre, env, obs)
            carried = policy.scene_prior if not policy._queue else None  # the prior this call plans from
            if carried is not None:
                blind = all(v.max() == 0 for v in obs["pixels"].values())
                n = sum(len(g) for g in gaps.values())
                gaps["view_less" if blind else "seeing"].append(action_gap(policy, batch, carried, seed=a.seed + n))
            with torch.inference_mode():
                action = post(policy.select_action(batch))[0].numpy()
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
        print(f"  episode {ep + 1}/{a.episodes}: {len(gaps['view_less'])} view-less calls so far", flush=True)
    env.close()
    result = {k: summary(v) for k, v in gaps.items()}
    view_less = result["view_less"]["action_gap_mean"]
    result["prior_reaches_actions"] = None if view_less is None else view_less >= THRESHOLD
    return result


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_replay_args(p, episodes=20)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    result = {"checkpoint": str(a.checkpoint), "task": a.task, "events": a.events, "episodes": a.episodes,
              "seed": a.seed, "policy_args": a.policy_arg, "threshold": THRESHOLD, **measure(a)}
    print(json.dumps(result, indent=1))
    if a.out:
        write_json(a.out, result)


if __name__ == "__main__":
    main()
