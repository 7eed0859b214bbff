"""Which candidate the arm went for in a memory-task episode, beside success.

A failed remember_side episode is either the wrong pad (the cue was not read, or not kept) or the right pad
reached too loosely or too late (the reach itself). lerobot-eval reports success alone; this replays episodes
in-process with a checkpoint (seeds seed, seed+1, ..., the seeds lerobot-eval gives its episodes) and reports
per episode the candidate the gripper came closest to after the decision step, how close, and success. An
arm that never covered half its way to any candidate went for "none" (it held still or wandered).

    python benchmarks/memory_outcomes.py --checkpoint CKPT --task remember_side --episodes 50 \
        --seed 5000 --out outcomes.json [--events "show:cue@cue"] [--policy-arg prior_mode=cold]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

# MUJOCO_GL is set first.
from memory_replay import add_replay_args, load_replay, policy_overrides  # noqa: E402
from lerobot_evoscene.tools.result_file import write_json  # noqa: E402

NONE = "none"  # went for no candidate
COMMITTED = 0.5  # went for a candidate: came within this fraction of its distance at the decision step


def episode_outcome(policy, pre, post, env, seed: int) -> dict:
    """One episode: the answer, the candidate the arm came closest to after the decision, distances, success."""
    from lerobot_evoscene.tools.diagnostics import policy_step_action

    obs, _ = env.reset(seed=seed)
    task = env.unwrapped.task_obj
    points = task.candidates()
    policy.reset()
    closest = {name: np.inf for name in points}
    start: dict[str, float] = {}
    success, steps = False, 0
    for steps in range(1, env.unwrapped._max_episode_steps + 1):
        obs, _, terminated, truncated, info = env.step(policy_step_action(policy, pre, post, env, obs))
        if steps >= task.decision_step:
            grip = env.unwrapped.scene.grip_pos()
            for name, p in points.items():
                d = float(np.linalg.norm(grip - p))
                start.setdefault(name, d)
                closest[name] = min(closest[name], d)
        success = bool(info.get("is_success", False))
        if terminated or truncated:
            break
    went_for = min(closest, key=closest.get)
    if went_for not in start or closest[went_for] > COMMITTED * start[went_for]:
        went_for = NONE
    return {"seed": seed, "answer": task.answer(), "went_for": went_for, "success": success, "steps": steps,
            "closest_m": {k: round(v, 4) for k, v in closest.items()}, "radius_m": task.radius}


def outcomes(checkpoint: Path, task: str, episodes: int, seed: int, events: str = "", resolution: int = 96,
             msaa_samples: int = 0, policy_args: dict | None = None) -> dict:
    from lerobot_evoscene.tools.success_stats import wilson_percent

    policy, pre, post, env = load_replay(checkpoint, task, seed, events, resolution, msaa_samples, policy_args)
    rows = []
    for i in range(episodes):
        rows.append(episode_outcome(policy, pre, post, env, seed + i))
        print(f"episode {i + 1}/{episodes}: answer {rows[-1]['answer']}, went for {rows[-1]['went_for']}, "
              f"success {rows[-1]['success']}", flush=True)
    env.close()

    def rate(k: int, n: int) -> dict:
        return {"k": k, "n": n, "pc": round(100 * k / n, 1) if n else None,
                "wilson_95_pc": wilson_percent(k, n) if n else [0.0, 0.0]}

    right = [r for r in rows if r["went_for"] == r["answer"]]
    wrong = [r for r in rows if r["went_for"] not in (r["answer"], NONE)]
    return {
        "checkpoint": str(checkpoint), "task": task, "seed": seed, "events": events, "policy_args": policy_args or {},
        "success": rate(sum(r["success"] for r in rows), len(rows)),
        "went_for_answer": rate(len(right), len(rows)),
        "went_for_a_wrong_candidate": rate(len(wrong), len(rows)),
        "went_for_none": rate(len(rows) - len(right) - len(wrong), len(rows)),
        # Among episodes that committed to a candidate: the cue read and kept, whatever the reach's precision.
        "answer_among_committed": rate(len(right), len(right) + len(wrong)),
        "success_when_went_for_answer": rate(sum(r["success"] for r in right), len(right)),
        "median_closest_to_answer_m": round(float(np.median([r["closest_m"][r["answer"]] for r in rows])), 4),
        "episodes": rows,
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_replay_args(p, episodes=50)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    result = outcomes(a.checkpoint, a.task, a.episodes, a.seed, a.events, msaa_samples=a.msaa_samples,
                      policy_args=policy_overrides(a.policy_arg))
    summary = {k: v for k, v in result.items() if k != "episodes"}
    print(json.dumps(summary, indent=2))
    if a.out:
        write_json(a.out, result)


if __name__ == "__main__":
    main()
