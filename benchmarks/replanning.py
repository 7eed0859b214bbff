"""Does early re-planning on prior mismatch help when the scene changes mid-chunk? (`--policy.inference.replan_mismatch`)

    python benchmarks/replanning.py --checkpoint runs/demo/train/checkpoints/last/pretrained_model \
        --task reach --randomized --out benchmarks/results/replanning

1. Calibration: in-process rollouts with the check on and a threshold no mismatch reaches, collecting the prior
   mismatch at every check, undisturbed and under each disturbance. The threshold is a quantile of the
   undisturbed ones (`--quantile`), so an unsurprised policy keeps its chunk that often.
2. `lerobot-eval` of the same checkpoint, re-planning off and on, under each condition: undisturbed, the goal
   moved mid-episode (`--env.events=move:...`), each view blanked per step (`--env.view_dropout`), and every view
   dropped (`--env.view_dropout=1.0`). The number of re-plans is read from the evaluation's log.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import evidence  # noqa: E402  the evidence runner's cells, eval commands and statistics

from lerobot_evoscene.tools.result_file import write_json  # noqa: E402

REPLAN_LINE = "re-planning after"


def conditions(move: str, dropout: float) -> dict[str, tuple[float, str]]:
    """name -> (view dropout, events)"""
    return {"undisturbed": (0.0, ""), "goal_moved": (0.0, move), f"view_dropout_{dropout:g}": (dropout, ""),
            "blind": (1.0, "")}


def calibrate(checkpoint: Path, task: str, randomized: bool, msaa: int, conds: dict, episodes: int,
              seed: int) -> dict[str, list[float]]:
    """Prior mismatch at every check, per condition (the check on, a threshold it never reaches)."""
    import gymnasium as gym
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
    from lerobot_evoscene.envs.registration import GYM_IDS
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
    from lerobot_evoscene.tools.diagnostics import policy_step_action

    cfg = EvoSceneConfig.from_pretrained(checkpoint)
    cfg.inference.replan_mismatch = float("inf")
    policy = EvoScenePolicy.from_pretrained(checkpoint, config=cfg)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    out = {}
    for name, (dropout, events) in conds.items():
        env = gym.make(GYM_IDS[task], randomized=randomized, msaa_samples=msaa, view_dropout=dropout, events=events)
        values = []
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            policy.reset()
            for _ in range(env.unwrapped._max_episode_steps):
                checks = policy._replanner.checks
                action = policy_step_action(policy, pre, post, env, obs)
                if policy._replanner.checks > checks:
                    values.append(float(policy._replanner.last_mismatch.max()))
                obs, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    break
        env.close()
        out[name] = values
        print(f"  {name}: {len(values)} checks, mismatch median {np.median(values):.3f}, "
              f"90% {np.quantile(values, 0.9):.3f}", flush=True)
    return out


def main(argv: list[str] | None = None) -> None:
    from lerobot_evoscene.tools.lerobot_scripts import run_side_by_side

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, help="required unless --report")
    p.add_argument("--task", default="reach")
    p.add_argument("--randomized", action="store_true")
    p.add_argument("--msaa-samples", type=int, default=0)
    p.add_argument("--move", default="move:goal:0.0,0.1@6", help="the mid-episode displacement (an event)")
    p.add_argument("--dropout", type=float, default=0.25, help="per-view, per-step blanking probability")
    p.add_argument("--calibration-episodes", type=int, default=10)
    p.add_argument("--quantile", type=float, default=0.9, help="of the undisturbed mismatches: the threshold")
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--eval-seed", type=int, default=5000)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--report", action="store_true", help="only print the table of --out's replanning.json")
    a = p.parse_args(argv)
    out = a.out.resolve()
    if a.report:
        print_table(json.loads((out / "replanning.json").read_text()))
        return
    if a.checkpoint is None:
        p.error("--checkpoint is required (or --report)")
    out.mkdir(parents=True, exist_ok=True)
    conds = conditions(a.move, a.dropout)
    t0 = time.time()
    print("calibration: prior mismatch at the checks", flush=True)
    mismatch = calibrate(a.checkpoint.resolve(), a.task, a.randomized, a.msaa_samples, conds,
                         a.calibration_episodes, a.eval_seed + 100_000)
    threshold = float(np.quantile(mismatch["undisturbed"], a.quantile))
    print(f"threshold ({a.quantile:g} quantile of the undisturbed checks): {threshold:.4f}", flush=True)
    s = evidence.Settings(out, eval_episodes=a.eval_episodes, eval_seed=a.eval_seed)
    cell = evidence.Cell(a.task, a.randomized)
    results = {}
    for name, (dropout, events) in conds.items():
        jobs = {}
        for replan, value in (("off", 0.0), ("on", threshold)):
            extra = [f"--env.msaa_samples={a.msaa_samples}", f"--policy.inference.replan_mismatch={value}"]
            extra += [f"--env.events={events}"] if events else []
            folder = out / name / replan
            jobs[f"{name}/{replan}"] = (evidence.eval_command(s, cell, a.checkpoint.resolve(), folder, dropout,
                                                              tuple(extra)), out / name / f"{replan}.log")
            (out / name).mkdir(parents=True, exist_ok=True)
        run_side_by_side(jobs)
        for key, (_, log) in jobs.items():
            successes = evidence.read_successes(out / key)["successes"]
            results[key] = {**evidence.success_rate(successes), "successes": successes,
                            "replans": log.read_text().count(REPLAN_LINE),
                            "command": " ".join(str(c) for c in jobs[key][0])}
    summary = {"checkpoint": str(a.checkpoint), "task": a.task, "randomized": a.randomized,
               "threshold": threshold, "quantile": a.quantile, "conditions": {k: list(v) for k, v in conds.items()},
               "calibration": {k: {"checks": len(v), "median": float(np.median(v)), "q90": float(np.quantile(v, 0.9))}
                               for k, v in mismatch.items()},
               "results": results, "wall_min": round((time.time() - t0) / 60, 1)}
    write_json(out / "replanning.json", summary)
    print_table(summary)


def print_table(summary: dict) -> None:
    """The off / on table, with on against off paired over the same episodes (sign test)."""
    print(f"| condition | re-planning off | on (threshold {summary['threshold']:.3f}) | on - off (won/lost, p, Holm) | "
          "re-plans | mismatch median / 90% |")
    print("|---|---|---|---|---|---|")
    diffs = {name: evidence.paired_difference(summary["results"][f"{name}/on"]["successes"],
                                              summary["results"][f"{name}/off"]["successes"])
             for name in summary["conditions"]}
    evidence.holm_family(list(diffs.values()))
    for name in summary["conditions"]:
        off, on = summary["results"][f"{name}/off"], summary["results"][f"{name}/on"]
        cal = summary["calibration"][name]
        d = diffs[name]
        print(f"| {name} | {evidence.rate_text(off)} | {evidence.rate_text(on)} | {evidence.paired_text(d)} | "
              f"{on['replans']} | "
              f"{cal['median']:.3f} / {cal['q90']:.3f} |")
    print(f"wall: {summary['wall_min']} min")


if __name__ == "__main__":
    main()
