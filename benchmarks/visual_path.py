"""Train one suite task with the tiny preset's visual path and evaluate it three ways, with LeRobot's scripts.

    python benchmarks/visual_path.py --task reach --randomized --episodes 600 --steps 4000 \
        --out runs/visual/reach_rand [--policy-arg=--policy.scratch.random_shift_px=4 ...] [--eval-episodes 50]

Stages (each skipped when its output exists, so a stopped run resumes): record expert demonstrations,
lerobot-train, the scene-sensitivity proxy on every saved checkpoint, then lerobot-eval of the last checkpoint
as trained, with every view dropped (`--env.view_dropout=1.0`) and untrained (initial weights), on the same
evaluation seeds, the three side by side. Writes `<out>/result.json` and prints success rates with 95% Wilson intervals and the
training wall time.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lerobot_evoscene.tools.lerobot_scripts import BIN, SCRIPT_ENV, run_side_by_side, run_timed, suite_eval_command
from lerobot_evoscene.tools.result_file import write_json

REPO = Path(__file__).resolve().parents[1]


def eval_command(args, policy: Path, out: Path, dropout: float) -> list:
    return suite_eval_command(policy, out, args.task, args.randomized, episodes=args.eval_episodes,
                              seed=args.eval_seed, view_dropout=dropout)


def evaluate_all(args, runs: dict[str, tuple[Path, float]], out: Path) -> dict:
    """lerobot-eval of each (policy, view dropout), side by side (rendering-bound, one thread each)."""

    todo = {name: (eval_command(args, policy, out / f"eval_{name}", dropout), out / f"eval_{name}.log")
            for name, (policy, dropout) in runs.items() if not (out / f"eval_{name}" / "eval_info.json").is_file()}
    if todo:
        run_side_by_side(todo, env=SCRIPT_ENV)
    rates = {}
    for name in runs:
        per_ep = json.loads((out / f"eval_{name}" / "eval_info.json").read_text())["per_task"][0]["metrics"]
        rates[name] = {"successes": int(sum(per_ep["successes"])), "n": len(per_ep["successes"])}
    return rates


def main() -> None:
    from lerobot_evoscene.tools.success_stats import describe, wilson_percent

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", required=True)
    p.add_argument("--randomized", action="store_true")
    p.add_argument("--episodes", type=int, default=600)
    p.add_argument("--data", type=Path, default=None, help="an existing recording to train on (else recorded)")
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--save-freq", type=int, default=1000)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--n-action-steps", type=int, default=4)
    p.add_argument("--config", type=Path, default=REPO / "policy_configs" / "evoscene_tiny.json")
    p.add_argument("--policy-arg", action="append", default=[], help="extra --policy.* override, repeatable")
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--eval-seed", type=int, default=5000)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    repo_id = f"local/{args.task}"
    data = (args.data or out / "data").resolve()
    if not (data / "meta" / "info.json").is_file():
        run_timed([sys.executable, "-m", "lerobot_evoscene.data.record_suite", f"--root={data}", f"--repo-id={repo_id}",
                   f"--task={args.task}", f"--episodes={args.episodes}", "--no-teacher",
                   *(["--randomized"] if args.randomized else [])], out / "record.log")

    train_dir = out / "train"
    overrides = [f"--policy.n_action_steps={args.n_action_steps}", *args.policy_arg]
    timing = out / "train_wall_s.json"
    if not timing.is_file():
        wall = run_timed([BIN / "lerobot-train", f"--config_path={args.config}", f"--dataset.repo_id={repo_id}",
                          f"--dataset.root={data}", f"--output_dir={train_dir}", f"--steps={args.steps}",
                          f"--batch_size={args.batch_size}", f"--save_freq={args.save_freq}", f"--seed={args.seed}",
                          *overrides], out / "train.log")
        write_json(timing, {"train_wall_s": round(wall, 1)})
    ckpts = sorted((p for p in (train_dir / "checkpoints").iterdir() if p.name.isdigit()), key=lambda p: int(p.name))

    sensitivity = {}
    for c in ckpts:
        f = out / f"sensitivity_{c.name}.json"
        if not f.is_file():
            run_timed([sys.executable, "-m", "lerobot_evoscene.tools.scene_sensitivity", f"--checkpoint={c / 'pretrained_model'}",
                       f"--task={args.task}", *(["--randomized"] if args.randomized else []), f"--out={f}"],
                      out / f"sensitivity_{c.name}.log")
        sensitivity[int(c.name)] = json.loads(f.read_text())

    last = ckpts[-1] / "pretrained_model"
    untrained = out / "untrained" / "pretrained_model"
    if not (untrained / "model.safetensors").is_file():
        from lerobot_evoscene.tools.demo import save_untrained

        ns = argparse.Namespace(config=args.config, seed=args.seed, n_action_steps=args.n_action_steps,
                                chunk_size=json.loads((last / "config.json").read_text())["chunk_size"], hooks=None,
                                policy_arg=args.policy_arg)
        save_untrained(ns, data, repo_id, untrained)
    rates = evaluate_all(args, {"trained": (last, 0.0), "blind": (last, 1.0), "untrained": (untrained, 0.0)}, out)
    for r in rates.values():
        r["pc"] = 100 * r["successes"] / r["n"]
        r["wilson_95_pc"] = wilson_percent(r["successes"], r["n"])
    result = {"task": args.task, "randomized": args.randomized, "steps": args.steps, "batch_size": args.batch_size,
              "n_action_steps": args.n_action_steps, "policy_args": args.policy_arg, "data": str(data),
              "eval_seed": args.eval_seed, **json.loads(timing.read_text()), "success": rates,
              "scene_sensitivity": {str(k): {m: round(v[m], 3) for m in ("policy_spread_ratio", "policy_cosine",
                                                                          "blind_spread_ratio", "blind_cosine")}
                                    for k, v in sensitivity.items()}}
    write_json(out / "result.json", result)
    print(f"{args.task} ({'Rand' if args.randomized else 'Clean'}), {args.steps} steps, trained in "
          f"{result['train_wall_s'] / 60:.1f} min")
    for name, r in rates.items():
        print(f"  {name:10s} {describe(r['successes'], r['n'])}")
    for step, s in result["scene_sensitivity"].items():
        print(f"  scene sensitivity at {step}: spread {s['policy_spread_ratio']:.2f}x expert, cosine "
              f"{s['policy_cosine']:.2f} (blind: {s['blind_spread_ratio']:.2f}x, {s['blind_cosine']:.2f})")


if __name__ == "__main__":
    main()
