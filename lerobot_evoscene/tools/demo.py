"""The main job, end to end: record demonstrations, train EvoScene with lerobot-train, evaluate the trained and
the untrained policy with lerobot-eval, export a deployment checkpoint, reload it and act, draw diagnostics.

    python -m lerobot_evoscene.tools.demo --out runs/demo [--task push --episodes 60 --steps 1500 ...]

Sizes are parameters: the defaults finish in 16-22 minutes on a 2-core CPU; the same command with a
larger dataset, more steps and another preset (`--config`) is a real run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

from lerobot_evoscene.tools.lerobot_scripts import BIN, run_logged, run_side_by_side, suite_eval_command
from lerobot_evoscene.tools.result_file import write_json

REPO = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO / "policy_configs" / "evoscene_tiny.json"


def banner(step: int, total: int, text: str) -> None:
    print(f"\n[{step}/{total}] {text}", flush=True)


def policy_overrides(args) -> list[str]:
    out = [f"--policy.n_action_steps={args.n_action_steps}", f"--policy.chunk_size={args.chunk_size}"]
    if args.hooks is not None:
        out.append(f"--policy.loss_hooks={json.dumps(list(args.hooks))}")
    return out + list(args.policy_arg)


def train_config(args, data_root: Path, repo_id: str):
    """The TrainPipelineConfig lerobot-train will see (preset + the demo's overrides)."""
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    return draccus.parse(TrainPipelineConfig, config_path=str(args.config),
                         args=[f"--dataset.repo_id={repo_id}", f"--dataset.root={data_root}",
                               f"--seed={args.seed}", *policy_overrides(args)])


def save_untrained(args, data_root: Path, repo_id: str, dst: Path) -> Path:
    """The same policy as the trained one, at initialisation, saved as a checkpoint folder for lerobot-eval."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    cfg = train_config(args, data_root, repo_id)
    meta = LeRobotDatasetMetadata(repo_id, root=data_root)
    torch.manual_seed(args.seed)
    policy = make_policy(cfg.policy, ds_meta=meta)
    pre, post = make_pre_post_processors(cfg.policy, dataset_stats=meta.stats)
    dst.mkdir(parents=True, exist_ok=True)
    policy.eval()
    policy.save_pretrained(dst)
    pre.save_pretrained(dst)
    post.save_pretrained(dst)
    return dst


def eval_command(policy_path: Path, out: Path, args, view_dropout: float = 0.0) -> list:
    """lerobot-eval on the demo's task; view_dropout=1.0 blanks every camera at every step (a blind policy)."""
    return suite_eval_command(policy_path, out, args.task, args.randomized, episodes=args.eval_episodes,
                              seed=args.eval_seed, view_dropout=view_dropout,
                              extra=(f"--env.resolution={args.resolution}", f"--env.msaa_samples={args.msaa_samples}"))


def act_once(deploy: Path, args) -> list[float]:
    """Reload the exported folder and produce one action on a fresh env observation."""
    import gymnasium as gym
    import torch
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.envs.registration import GYM_IDS
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    policy = EvoScenePolicy.from_pretrained(deploy)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(deploy))
    env = gym.make(GYM_IDS[args.task], resolution=args.resolution, randomized=args.randomized,
                   msaa_samples=args.msaa_samples)
    obs, _ = env.reset(seed=args.eval_seed)
    batch = preprocess_observation({"pixels": {k: v[None] for k, v in obs["pixels"].items()},
                                    "agent_pos": obs["agent_pos"][None]})
    batch["task"] = [env.unwrapped.task_description]
    with torch.inference_mode():
        action = post(policy.select_action(pre(batch)))
    env.close()
    return [round(float(a), 4) for a in action[0]]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="where every artifact goes")
    p.add_argument("--task", default="reach", help="suite task (reach, pick_place, push, stack, cue_goal)")
    p.add_argument("--episodes", type=int, default=150, help="expert demonstrations to record")
    p.add_argument("--randomized", action=argparse.BooleanOptionalAction, default=True,
                   help="Rand placements (default; reach's marker can be anywhere, so only a policy that sees it "
                        "succeeds); --no-randomized for Clean")
    p.add_argument("--resolution", type=int, default=96)
    p.add_argument("--msaa-samples", type=int, default=0,
                   help="anti-aliasing samples per pixel, for recording and every evaluation alike (0: the demo's "
                        "default, about 2x faster rendering on a CPU than MuJoCo's 4)")
    p.add_argument("--steps", type=int, default=1800, help="lerobot-train steps")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--chunk-size", type=int, default=16)
    p.add_argument("--n-action-steps", type=int, default=4, help="executed actions per chunk (re-observation period)")
    p.add_argument("--hooks", nargs="*", default=["rep", "pred", "geo"],
                   help="training-only loss hooks (Geometric Anchor rep/geo, Scene Predictor pred); --hooks alone: none")
    p.add_argument("--eval-episodes", type=int, default=50, help="episodes per evaluation (three evaluations)")
    p.add_argument("--eval-seed", type=int, default=10_000, help="eval seeds differ from the recording seeds")
    p.add_argument("--probe-episodes", type=int, default=40,
                   help="recorded episodes the s_p depth probe reads (the first ones; the last fifth of them are held out)")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="lerobot-train preset")
    p.add_argument("--policy-arg", action="append", default=[], help="extra --policy.* override, repeatable")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    p.add_argument("--verbose", action="store_true",
                   help="also show the video encoders' and datasets' own output while recording")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    out: Path = args.out.resolve()
    if out.exists():
        if not args.overwrite:
            raise SystemExit(f"{out} exists; pass --overwrite to replace it or --out for another folder.")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    logs = out / "logs"
    logs.mkdir()
    t0 = time.time()
    total = 6
    repo_id = f"local/{args.task}"
    data_root = out / "data" / args.task

    banner(1, total, f"Recording {args.episodes} expert demonstrations of `{args.task}` -> {data_root}")
    from lerobot_evoscene.data.record_suite import record_suite_report

    report = record_suite_report(data_root, repo_id, args.task, args.episodes, seed=args.seed,
                                 randomized=args.randomized, resolution=args.resolution, teacher=True,
                                 msaa_samples=args.msaa_samples, verbose=args.verbose)
    print("  " + report.summary(), flush=True)

    banner(2, total, f"Training EvoScene ({args.config.name}, {args.steps} steps) with lerobot-train")
    policy_cfg = train_config(args, data_root, repo_id).policy
    if policy_cfg.loss_hooks:
        from lerobot_evoscene.data.precompute_teachers import precompute_teachers

        precompute_teachers(data_root, repo_id, teacher=policy_cfg.teacher, image_size=policy_cfg.image_size,
                            template_bank_size=policy_cfg.template_bank_size,
                            scene_decoder_tokens=policy_cfg.scene_decoder_tokens,
                            teacher_model_path=policy_cfg.teacher_model_path, output=policy_cfg.teacher_cache)
    train_dir = out / "train"
    run_logged([BIN / "lerobot-train", f"--config_path={args.config}", f"--dataset.repo_id={repo_id}",
                f"--dataset.root={data_root}", f"--output_dir={train_dir}", f"--steps={args.steps}",
                f"--batch_size={args.batch_size}", f"--save_freq={args.steps}", f"--seed={args.seed}",
                *policy_overrides(args)], logs / "train.log")
    ckpt = train_dir / "checkpoints" / "last" / "pretrained_model"

    untrained_ckpt = save_untrained(args, data_root, repo_id, out / "untrained" / "pretrained_model")
    banner(3, total, f"Evaluating with lerobot-eval, {args.eval_episodes} episodes each, side by side: the trained "
                     "policy (videos), the same with every camera view dropped (--env.view_dropout=1.0), and the "
                     "policy untrained (initial weights)")
    runs = {"trained": (ckpt, 0.0), "blind": (ckpt, 1.0), "untrained": (untrained_ckpt, 0.0)}
    run_side_by_side({name: (eval_command(policy, out / f"eval_{name}", args, dropout), logs / f"eval_{name}.log")
                      for name, (policy, dropout) in runs.items()})
    trained, blind, untrained = (json.loads((out / f"eval_{name}" / "eval_info.json").read_text())["overall"]
                                 for name in runs)
    for name, r in zip(runs, (trained, blind, untrained)):
        print(f"  {name:10s} success {r['pc_success']:.1f}% over {r['n_episodes']} episodes")

    banner(4, total, "Exporting the deployment checkpoint (no training-only heads)")
    from lerobot_evoscene.tools.export import export_deployment

    card = (f"\n## Evaluation\n\n`{args.task}` in the EvoScene Fetch suite, {trained['n_episodes']} episodes: "
            f"success {trained['pc_success']:.1f}% (every view dropped: {blind['pc_success']:.1f}%; untrained: "
            f"{untrained['pc_success']:.1f}%), trained for "
            f"{args.steps} steps on {args.episodes} demonstrations.\n")
    deploy = export_deployment(ckpt, out / "deploy", card_extra=card)

    banner(5, total, "Reloading the exported folder with from_pretrained and acting once")
    action = act_once(deploy, args)
    print(f"  action: {action}")

    banner(6, total, "Diagnostics: scene depth read from s_p alone (a linear probe), the g_depth decode, and an "
                     "end-effector trajectory")
    from lerobot_evoscene.tools.diagnostics import plot_trajectory, scene_depth_figure
    from lerobot_evoscene.tools.scene_probe import probe_figure, scene_depth_probe

    figures = out / "figures"
    probe = scene_depth_probe(ckpt, data_root, repo_id, max_episodes=args.probe_episodes)
    probe_png = probe_figure(probe, figures / "scene_depth_probe.png")
    probe.pop("_figure")
    write_json(out / "scene_depth_probe.json", probe)
    depth_png = scene_depth_figure(ckpt, data_root, repo_id, figures / "scene_depth.png")
    traj_png = plot_trajectory(deploy, args.task, args.resolution, args.eval_seed, figures / "trajectory.png",
                               randomized=args.randomized, msaa_samples=args.msaa_samples)

    def rel(p: Path) -> str:  # the folder can move (or be committed): paths are relative to it
        return str(Path(p).relative_to(out))

    summary = {
        "task": args.task,
        "randomized": args.randomized,
        "msaa_samples": args.msaa_samples,
        "success_trained_pc": trained["pc_success"],
        "success_blind_pc": blind["pc_success"],
        "success_untrained_pc": untrained["pc_success"],
        "eval_episodes": trained["n_episodes"],
        "eval_seed": args.eval_seed,
        "action_from_reloaded_export": action,
        "scene_depth_probe_abs_rel": {k: round(v["mean"]["abs_rel"], 4) for k, v in probe["results"].items()},
        "wall_time_s": round(time.time() - t0, 1),
        "artifacts": {
            "dataset": rel(data_root),
            "training_checkpoint": rel(ckpt),
            "eval_info": rel(out / "eval_trained" / "eval_info.json"),
            "videos": rel(out / "eval_trained" / "videos"),
            "blind_eval_info": rel(out / "eval_blind" / "eval_info.json"),
            "untrained_eval_info": rel(out / "eval_untrained" / "eval_info.json"),
            "deployment_checkpoint": rel(deploy),
            "scene_depth_probe": rel(out / "scene_depth_probe.json"),
            "figures": [rel(p) for p in (probe_png, depth_png, traj_png) if p],
            "logs": rel(logs),
        },
    }
    write_json(out / "summary.json", summary)
    print("\n=== EvoScene demo finished in {:.1f} min ===".format(summary["wall_time_s"] / 60))
    setting = "Rand" if args.randomized else "Clean"
    print(f"success on `{args.task}` ({setting}): trained {trained['pc_success']:.1f}%  vs every view dropped "
          f"{blind['pc_success']:.1f}%  vs untrained {untrained['pc_success']:.1f}%  ({trained['n_episodes']} "
          "episodes each)")
    print(f"artifacts under {out}:")
    for name, path in summary["artifacts"].items():
        print(f"  {name:22s} {path}")
    print(f"  {'summary':22s} {out / 'summary.json'}")
    return summary


if __name__ == "__main__":
    main()
