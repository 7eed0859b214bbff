"""Re-observing off the trained key frames: fixed against sampled key-frame offsets (`--policy.key_frame_sampling`).

    python benchmarks/reobservation.py --data runs/data/reach_rand400 --repo-id local/reach_rand \
        --steps 2000 --out runs/reobservation

The paper trains the scene branch only at fixed key-frame offsets {k_i}, so a deployment that re-observes after
another count writes back a prior the model never learned to read (with fixed offsets the nearest key frame is
taken). Two policies are trained on the same recording and budget, both with 4 actions per call (key frames
2, 3, 4 when fixed): one with fixed offsets, one with sampled offsets. Each is then evaluated re-observing every
4, 8, 12 and 16 steps (`--policy.n_action_steps`) by LeRobot's own `lerobot-eval`, on the same evaluation seeds:
as trained (recurrent prior), with the cold prior at every call, and with every view dropped. Per setting it also replays episodes in-process and reports the prior
mismatch:
  - cold gap: how far the written-back prior moves s_p from the s_p the cold (first-chunk) prior gives on the
    same observation (0: the prior is ignored);
  - carried gap: how far the observation moves s_p from the written-back prior (`prior_mismatch`, the figure
    `last_chunk_info` reports; 0: the previous chunk predicted this scene);
both mean squared differences of standardized slots (about 2 for unrelated scenes); and
  - action gap: the same chunk denoised from the written-back and from the cold prior with one shared noise,
    mean |difference| over mean |action| (0: the prior does not reach the actions).

Stages are skipped when their output exists, so a stopped run resumes. Writes `<out>/result.json`.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import evidence  # noqa: E402  the evidence runner's rows, training and statistics

from lerobot_evoscene.tools.lerobot_scripts import SCRIPT_ENV, run_side_by_side  # noqa: E402
from lerobot_evoscene.tools.result_file import write_json  # noqa: E402

VARIANTS = {
    "fixed": evidence.Row(preset="ablation_full.json", note="the paper's fixed key-frame offsets (2, 3, 4)"),
    "sampled": evidence.Row(preset="ablation_full.json", train_args=("--policy.key_frame_sampling=sampled",),
                            note="per-sample key-frame offsets from 1..16, the offset embedded"),
}


def mismatch(checkpoint: Path, task: str, randomized: bool, interval: int, episodes: int, seed: int) -> dict:
    """Cold, carried and action gaps at every chunk that starts from a carried prior, over in-process episodes."""
    import gymnasium as gym
    import torch
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
    from lerobot_evoscene.envs.registration import GYM_IDS
    from lerobot_evoscene.model.scene_prefix import standardize
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
    from lerobot_evoscene.tools.diagnostics import action_gap as chunk_action_gap
    from lerobot_evoscene.tools.diagnostics import policy_batch

    cfg = EvoSceneConfig.from_pretrained(checkpoint)
    cfg.n_action_steps = interval
    policy = EvoScenePolicy.from_pretrained(checkpoint, config=cfg)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    env = gym.make(GYM_IDS[task], randomized=randomized)
    cold_gap, carried_gap, action_gap = [], [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        policy.reset()
        for _ in range(env.unwrapped._max_episode_steps):
            batch = policy_batch(pre, env, obs)
            planning = not policy._queue
            carried = policy.scene_prior  # the prior this call starts from, if it plans
            with torch.no_grad():
                action = post(policy.select_action(batch))[0].numpy()
                info = policy.last_chunk_info
                if planning and info["prior_mismatch"] is not None:
                    inp = policy._inputs(batch, training=False)
                    cold = policy.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask,
                                                      policy.model.first_chunk_prior(1)).s_p
                    cold_gap.append(float(((standardize(info["s_p"]) - standardize(cold)) ** 2).mean()))
                    carried_gap.append(float(info["prior_mismatch"].max()))
                    # The same chunk from both priors with one shared noise: what the prior does to the actions.
                    action_gap.append(chunk_action_gap(policy, batch, carried, seed=len(action_gap)))
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    env.close()
    return {"episodes": episodes, "chunks": len(cold_gap),
            "cold_gap_mean": round(statistics.mean(cold_gap), 4) if cold_gap else None,
            "carried_gap_mean": round(statistics.mean(carried_gap), 4) if carried_gap else None,
            "action_gap_mean": round(statistics.mean(action_gap), 4) if action_gap else None}


def main(argv: list[str] | None = None) -> None:
    from lerobot_evoscene.envs.tasks import make_task

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="a recording of the task, teacher data included")
    p.add_argument("--repo-id", required=True)
    p.add_argument("--task", default="reach")
    p.add_argument("--randomized", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--intervals", default="4,8,12,16", help="re-observation periods to evaluate")
    p.add_argument("--mismatch-episodes", type=int, default=10)
    p.add_argument("--parallel-evals", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--steps", type=int, default=1800, help="lerobot-train steps of each variant")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--eval-seed", type=int, default=5000)
    p.add_argument("--train-arg", action="append", default=[], help="extra lerobot-train argument for both")
    args = p.parse_args(argv)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    s = evidence.Settings(out=out, steps=args.steps, batch_size=args.batch_size, eval_episodes=args.eval_episodes,
                          eval_seed=args.eval_seed, extra_train_args=args.train_arg)
    intervals = [int(x) for x in args.intervals.split(",")]
    data = args.data.resolve()
    name = args.repo_id.split("/")[-1]
    t0 = time.time()

    # Training: both variants side by side (one teacher file serves both, computed first).
    train_dirs = {v: out / v / "train" for v in VARIANTS}
    for d in train_dirs.values():
        d.parent.mkdir(exist_ok=True)
    evidence.prepare_teachers(VARIANTS["fixed"], evidence.train_args(s, VARIANTS["fixed"], data, name, args.seed,
                                                                     train_dirs["fixed"]), data, name)
    with ThreadPoolExecutor(len(VARIANTS)) as pool:
        futures = {v: pool.submit(evidence.train_once, s, row, data, name, args.seed, train_dirs[v])
                   for v, row in VARIANTS.items()}
        train = {v: f.result() for v, f in futures.items()}
    ckpts = {v: d / "checkpoints" / "last" / "pretrained_model" for v, d in train_dirs.items()}

    # lerobot-eval: every (variant, interval) as trained, with every view dropped and with the cold prior at every
    # call (what the carried prior changes), a few side by side.
    cell = evidence.Cell(args.task, args.randomized)
    kinds = {"trained": (0.0, ()), "blind": (1.0, ()), "cold_prior": (0.0, ("--policy.prior_mode=cold",))}
    runs = {f"{v}_every{n}_{kind}": (v, n, dropout, extra) for v in VARIANTS for n in intervals
            for kind, (dropout, extra) in kinds.items()}
    todo = {k: (evidence.eval_command(s, cell, ckpts[v], out / "eval" / k, d, (f"--policy.n_action_steps={n}", *x)),
                out / "eval" / f"{k}.log")
            for k, (v, n, d, x) in runs.items() if not (out / "eval" / k / "eval_info.json").is_file()}
    (out / "eval").mkdir(exist_ok=True)
    names = list(todo)
    for i in range(0, len(names), args.parallel_evals):
        run_side_by_side({k: todo[k] for k in names[i:i + args.parallel_evals]}, env=SCRIPT_ENV)
    evals = {k: evidence.read_successes(out / "eval" / k) for k in runs}

    # In-process prior mismatch per (variant, interval).
    gaps_file = out / "mismatch.json"
    gaps = json.loads(gaps_file.read_text()) if gaps_file.is_file() else {}
    for v in VARIANTS:
        for n in intervals:
            key = f"{v}_every{n}"
            if key not in gaps:
                gaps[key] = mismatch(ckpts[v], args.task, args.randomized, n, args.mismatch_episodes,
                                     args.eval_seed)
                write_json(gaps_file, gaps)
                print(f"  {key}: {gaps[key]}", flush=True)

    def rate(k):
        return evidence.success_rate(evals[k]["successes"])

    table = {f"{v}_every{n}": {"variant": v, "every": n, "trained": rate(f"{v}_every{n}_trained"),
                               "blind": rate(f"{v}_every{n}_blind"), **gaps[f"{v}_every{n}"]}
             for v in VARIANTS for n in intervals}
    def paired(a: str, b: str) -> dict:  # b against a on the same evaluation episodes
        return evidence.paired_difference(evals[b]["successes"], evals[a]["successes"])

    for v in VARIANTS:
        for n in intervals:
            row = table[f"{v}_every{n}"]
            row["cold_prior"] = rate(f"{v}_every{n}_cold_prior")
            row["recurrent_vs_cold_prior"] = paired(f"{v}_every{n}_cold_prior", f"{v}_every{n}_trained")
    for n in intervals:
        table[f"sampled_every{n}"]["vs_fixed"] = paired(f"fixed_every{n}_trained", f"sampled_every{n}_trained")
    evidence.holm_family([d for r in table.values() for d in (r.get("recurrent_vs_cold_prior"), r.get("vs_fixed"))
                          if d])  # the table's comparisons, one family
    result = {"task": args.task, "randomized": args.randomized, "data": str(args.data), "steps": args.steps,
              "batch_size": args.batch_size, "eval_seed": args.eval_seed, "chance": make_task(args.task).chance,
              "variants": {v: {"note": r.note, "train": train[v]} for v, r in VARIANTS.items()},
              "settings": table, "wall_s_this_run": round(time.time() - t0, 1)}
    write_json(out / "result.json", result)
    pc = evidence.rate_text

    def diff(d):
        return evidence.paired_text(d) if d else "-"

    print("\n| setting | recurrent prior | every view dropped | cold prior | recurrent - cold | sampled - fixed "
          "| cold gap | carried gap | action gap |\n|---|---|---|---|---|---|---|---|---|")
    for k, r in table.items():
        print(f"| {k} | {pc(r['trained'])} | {pc(r['blind'])} | {pc(r['cold_prior'])} | "
              f"{diff(r['recurrent_vs_cold_prior'])} | {diff(r.get('vs_fixed'))} | {r['cold_gap_mean']} | "
              f"{r['carried_gap_mean']} | {r['action_gap_mean']} |")
    print(f"chance {result['chance']}; wall this run {result['wall_s_this_run'] / 60:.1f} min")


if __name__ == "__main__":
    main()
