"""Diagnostics figures from a checkpoint: geometry decoded from the scene representation, and end-effector
trajectories of an evaluation episode.

    python -m lerobot_evoscene.tools.diagnostics scene-depth --checkpoint CKPT --dataset-root DIR --repo-id ID --out fig.png
    python -m lerobot_evoscene.tools.diagnostics trajectory --checkpoint CKPT --task push --out traj.png
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import torch

from lerobot_evoscene.envs.rendering import MSAA_SAMPLES

os.environ.setdefault("MUJOCO_GL", "egl")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def policy_batch(pre, env, obs) -> dict:
    """One raw env observation as the policy's batch of one, through its preprocessor, as lerobot-eval feeds it."""
    from lerobot.envs.utils import preprocess_observation

    batch = preprocess_observation({"pixels": {k: v[None] for k, v in obs["pixels"].items()},
                                    "agent_pos": obs["agent_pos"][None]})
    batch["task"] = [env.unwrapped.task_description]
    return pre(batch)


@torch.no_grad()
def action_gap(policy, batch: dict, carried: torch.Tensor, seed: int) -> float:
    """The same chunk denoised from the carried and from the cold (first-chunk) prior with one shared noise:
    mean |difference| over mean |action| (0: the prior does not reach the actions)."""
    inp = policy._inputs(batch, training=False)
    torch.manual_seed(seed)
    noise = policy._noise(1, inp.state.device)
    a_carried, _ = policy._sample(inp, carried, noise)
    a_cold, _ = policy._sample(inp, policy.model.first_chunk_prior(1), noise)
    return float((a_carried - a_cold).abs().mean() / a_cold.abs().mean())


def policy_step_action(policy, pre, post, env, obs) -> np.ndarray:
    """The action `policy` takes on one raw env observation, through its pre- and post-processors."""
    with torch.inference_mode():
        return post(policy.select_action(policy_batch(pre, env, obs)))[0].numpy()


def rollout_trajectory(policy_dir: Path, task: str, resolution: int, seed: int, randomized: bool = False,
                       msaa_samples: int = MSAA_SAMPLES):
    """One episode with the policy and one with the scripted expert from the same initial state."""
    import gymnasium as gym
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.envs.experts import run_expert_episode
    from lerobot_evoscene.envs.registration import GYM_IDS
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    policy = EvoScenePolicy.from_pretrained(policy_dir)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(policy_dir))
    env = gym.make(GYM_IDS[task], resolution=resolution, randomized=randomized, msaa_samples=msaa_samples)
    obs, info = env.reset(seed=seed)
    policy.reset()
    path, success = [obs["agent_pos"][:3].copy()], False
    for _ in range(env.unwrapped._max_episode_steps):
        obs, _, terminated, truncated, info = env.step(policy_step_action(policy, pre, post, env, obs))
        path.append(obs["agent_pos"][:3].copy())
        success = bool(info.get("is_success", False))
        if terminated or truncated:
            break
    expert_path = []
    run_expert_episode(env.unwrapped, seed, on_step=lambda o, a, i: expert_path.append(o["agent_pos"][:3].copy()))
    env.close()
    return np.stack(path), (np.stack(expert_path) if expert_path else None), success


def plot_trajectory(policy_dir: Path, task: str, resolution: int, seed: int, out: Path,
                    randomized: bool = False, msaa_samples: int = MSAA_SAMPLES) -> Path:
    plt = _pyplot()
    path, expert, success = rollout_trajectory(Path(policy_dir), task, resolution, seed, randomized, msaa_samples)
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*path.T, "-o", ms=2, color="tab:blue", label=f"EvoScene ({'success' if success else 'failure'})")
    if expert is not None:
        ax.plot(*expert.T, "--", color="tab:gray", label="scripted expert")
    ax.scatter(*path[0], color="k", s=30, label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(f"End-effector trajectory, {task}, seed {seed}")
    ax.legend(loc="upper left", fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out


def patches_to_image(features: torch.Tensor, grid: int, sub: int) -> np.ndarray:
    """(grid², sub²) per-patch sub-cells, row-major as the sim-geometry teacher lays them -> (grid·sub)² image."""
    return features.reshape(grid, grid, sub, sub).permute(0, 2, 1, 3).reshape(grid * sub, grid * sub).numpy()


@torch.no_grad()
def decode_scene_depth(checkpoint: Path, dataset_root: Path, repo_id: str, frame: int = 0):
    """Run the local depth anchor g_depth of a training checkpoint on one recorded frame.

    Returns (rgb per view, decoded depth per view, teacher depth per view, view names) in metres at the
    teacher's patch resolution, or None if the checkpoint has no `geo` head on the sim-geometry teacher.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.data.video import video_backend
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
    from lerobot_evoscene.teachers.base import view_name
    from lerobot_evoscene.teachers.sim_geometry import DEPTH_SUBGRID, depth_key, log_depth_features

    policy = EvoScenePolicy.from_pretrained(checkpoint)
    if "geo" not in policy.loss_hooks or policy.config.teacher != "sim_geometry":
        return None
    hook = policy.loss_hooks["geo"]
    _require_trained_head(Path(checkpoint), "geo", hook)
    grid = hook.grid.depth_grid
    ds = LeRobotDataset(repo_id, root=dataset_root, video_backend=video_backend())
    item = ds[frame]
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    keep = {k: v for k, v in item.items() if k.startswith("observation.") or k in ("task", "index")}
    batch = pre(keep)
    inp = policy._inputs(batch, training=False)
    prior = policy.model.first_chunk_prior(1)
    prefix = policy.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, prior)
    pred = hook.decoder(prefix.image_hidden, prefix.s_obs, prefix.s_p)[0]  # (V, grid², sub²) log-depth
    from lerobot_evoscene.data.teacher_data import read_columns

    views = [view_name(k) for k in policy.image_keys]
    data = read_columns(dataset_root, [depth_key(v) for v in views])
    row = int((data["index"] == int(item["index"])).nonzero()[0, 0])
    rgb, decoded, teacher = [], [], []
    for i, (key, view) in enumerate(zip(policy.image_keys, views)):
        depth = data[depth_key(view)][row].float()[None]
        target = log_depth_features(depth, grid, DEPTH_SUBGRID)[0]
        rgb.append(item[key].permute(1, 2, 0).numpy())
        decoded.append(np.exp(patches_to_image(pred[i].float(), grid, DEPTH_SUBGRID)))
        teacher.append(np.exp(patches_to_image(target, grid, DEPTH_SUBGRID)))
    return rgb, decoded, teacher, views


def _require_trained_head(checkpoint: Path, name: str, hook) -> None:
    """Refuse to draw from a head the checkpoint does not hold (loading re-initialises missing heads)."""
    from safetensors import safe_open

    with safe_open(str(checkpoint / "model.safetensors"), framework="pt") as f:
        saved = set(f.keys())
    missing = [k for k in hook.state_dict() if f"loss_hooks.{name}.{k}" not in saved]
    if missing:
        raise ValueError(
            f"{checkpoint} holds no trained `{name}` head weights for this version of the head ({len(missing)} "
            f"tensors missing, e.g. loss_hooks.{name}.{missing[0]}); it was saved by a deployment export or an "
            "older head layout. Use a training checkpoint (checkpoints/<step>/pretrained_model) of this version."
        )


def scene_depth_figure(checkpoint: Path, dataset_root: Path, repo_id: str, out: Path, frame: int = 0) -> Path | None:
    """Per-view depth decoded from the scene representation by the local depth anchor, beside the teacher's.

    Needs a training checkpoint with the `geo` loss hook (the deployment export has no decoder); returns None
    with a message otherwise.
    """
    result = decode_scene_depth(Path(checkpoint), Path(dataset_root), repo_id, frame)
    if result is None:
        print(f"  no `geo` head in {checkpoint}: scene-depth figure skipped")
        return None
    rgb, predicted, teacher, views = result
    plt = _pyplot()
    fig, axes = plt.subplots(3, len(views), figsize=(3 * len(views), 8.5), squeeze=False)
    for j, view in enumerate(views):
        # Colour range from the scene itself, not the far plane the views see past the table.
        vmin, vmax = float(np.percentile(teacher[j], 1)), float(np.percentile(teacher[j], 85))
        axes[0, j].imshow(rgb[j])
        axes[0, j].set_title(view)
        axes[1, j].imshow(predicted[j], cmap="magma_r", vmin=vmin, vmax=vmax)
        axes[1, j].set_title("g_depth decode", fontsize=9)
        im = axes[2, j].imshow(teacher[j], cmap="magma_r", vmin=vmin, vmax=vmax)
        axes[2, j].set_title("teacher depth")
        fig.colorbar(im, ax=axes[2, j], fraction=0.046, label="depth (m)")
    for a in axes.flat:
        a.axis("off")
    fig.suptitle("Depth decoded by g_depth (the geo head), which reads s_p, this view's obs slots and the other views'\n"
                 "image tokens, with this view's image tokens masked; tools/scene_probe.py decodes from s_p alone",
                 fontsize=9)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("scene-depth")
    d.add_argument("--checkpoint", type=Path, required=True)
    d.add_argument("--dataset-root", type=Path, required=True)
    d.add_argument("--repo-id", required=True)
    d.add_argument("--frame", type=int, default=0)
    d.add_argument("--out", type=Path, required=True)
    t = sub.add_parser("trajectory")
    t.add_argument("--checkpoint", type=Path, required=True)
    t.add_argument("--task", required=True)
    t.add_argument("--resolution", type=int, default=96)
    t.add_argument("--seed", type=int, default=10_000)
    t.add_argument("--randomized", action="store_true", help="Rand placements")
    t.add_argument("--msaa-samples", type=int, default=MSAA_SAMPLES, help="the training data's anti-aliasing samples")
    t.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if args.cmd == "scene-depth":
        print(scene_depth_figure(args.checkpoint, args.dataset_root, args.repo_id, args.out, args.frame))
    else:
        print(plot_trajectory(args.checkpoint, args.task, args.resolution, args.seed, args.out, args.randomized,
                              args.msaa_samples))


if __name__ == "__main__":
    main()
