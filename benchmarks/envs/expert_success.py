"""Scripted-expert success over seeded episodes, and step+render time, for every suite task.

    MUJOCO_GL=egl .venv/bin/python benchmarks/envs/expert_success.py --episodes 100 \
        --out benchmarks/envs/expert_success.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from lerobot_evoscene.envs.experts import run_expert_episode  # noqa: E402
from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv  # noqa: E402
from lerobot_evoscene.envs.tasks import TASK_NAMES  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tasks", default=",".join(TASK_NAMES))
    p.add_argument("--settings", default="clean,randomized")
    p.add_argument("--resolution", type=int, default=96)
    p.add_argument("--out", required=True)
    a = p.parse_args()
    results = []
    for setting in a.settings.split(","):
        for task in a.tasks.split(","):
            env = EvoSceneFetchEnv(task, resolution=a.resolution, randomized=setting == "randomized")
            t0 = time.perf_counter()
            outcomes = [run_expert_episode(env, a.seed + i) for i in range(a.episodes)]
            dt = time.perf_counter() - t0
            env.close()
            steps = np.array([n for _, n in outcomes])
            row = {
                "task": task,
                "setting": setting,
                "episodes": a.episodes,
                "successes": int(sum(ok for ok, _ in outcomes)),
                "success_rate": float(np.mean([ok for ok, _ in outcomes])),
                "failed_seeds": [a.seed + i for i, (ok, _) in enumerate(outcomes) if not ok],
                "mean_steps": float(steps.mean()),
                "max_steps": int(steps.max()),
                "episode_limit": env._max_episode_steps,
                "ms_per_step_incl_3_renders": 1000.0 * dt / steps.sum(),
            }
            results.append(row)
            print(json.dumps(row))
    meta = {"resolution": a.resolution, "seed": a.seed, "machine": f"{platform.machine()} {os.cpu_count()} cpus"}
    with open(a.out, "w") as f:
        json.dump({"meta": meta, "results": results}, f, indent=2)


if __name__ == "__main__":
    main()
