"""Does a checkpoint see? A one-minute proxy, run before an hour of evaluation.

    python -m lerobot_evoscene.tools.scene_sensitivity --checkpoint CKPT --task reach --randomized \
        [--scenes 40] [--actions 8] [--seed 5000] [--out result.json]

For each of N scenes (env seeds seed..seed+N-1) it takes the policy's first chunk from the reset
observation (cold prior, one fixed noise shared by all scenes, so only the scene differs) and the scripted
expert's first actions from the same state. It compares the mean displacement (x, y) of the first
`--actions` actions:
- spread: RMS over scenes of the deviation from the across-scene mean, policy against expert. A policy that
  only learned the mean motion has a spread near 0;
- cosine: per scene, between the policy's and the expert's displacement, averaged;
- the same policy with every view blanked, which a policy that reads its cameras should not match.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import torch

from lerobot_evoscene.envs.rendering import MSAA_SAMPLES
from lerobot_evoscene.tools.result_file import write_json

os.environ.setdefault("MUJOCO_GL", "egl")


def _spread(x: np.ndarray) -> float:
    return float(np.sqrt(((x - x.mean(axis=0)) ** 2).sum(axis=1).mean()))


def _cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a * b).sum(axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-9)


def scene_sensitivity(policy_dir: Path, task: str, randomized: bool, scenes: int, actions: int, seed: int,
                      resolution: int = 96, msaa_samples: int = MSAA_SAMPLES) -> dict:
    import gymnasium as gym
    from lerobot.envs.utils import preprocess_observation
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.envs.experts import make_expert
    from lerobot_evoscene.envs.registration import GYM_IDS
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    policy = EvoScenePolicy.from_pretrained(policy_dir)
    policy.eval()
    if actions > policy.config.chunk_size:
        raise ValueError(f"--actions {actions} exceeds the policy's chunk_size {policy.config.chunk_size}.")
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(policy_dir))
    env = gym.make(GYM_IDS[task], resolution=resolution, randomized=randomized, msaa_samples=msaa_samples)
    observations, expert_moves = [], []
    for s in range(seed, seed + scenes):
        obs, _ = env.reset(seed=s)
        observations.append(obs)
        expert, moves = make_expert(task), []
        for _ in range(actions):
            act = expert(env.unwrapped)
            moves.append(act[:2])
            env.step(act)
        expert_moves.append(np.mean(moves, axis=0))
    env.close()

    def first_moves(blind: bool) -> np.ndarray:
        pixels = {k: np.stack([o["pixels"][k] for o in observations]) for k in observations[0]["pixels"]}
        if blind:
            pixels = {k: np.zeros_like(v) for k, v in pixels.items()}
        batch = preprocess_observation({"pixels": pixels, "agent_pos": np.stack([o["agent_pos"] for o in observations])})
        batch["task"] = [env.unwrapped.task_description] * scenes
        g = torch.Generator().manual_seed(0)
        cfg = policy.config
        a = torch.randn(1, cfg.chunk_size, policy.action_dim, generator=g).expand(scenes, -1, -1)
        z = torch.randn(1, policy.model.num_scene_frames, cfg.n_prior_slots, policy.model.hidden_size,
                        generator=g).expand(scenes, -1, -1, -1)
        policy.reset()
        with torch.inference_mode():
            chunk = policy.predict_action_chunk(pre(batch), noise=(a, z))
            chunk = post(chunk)
        return chunk[:, :actions, :2].mean(dim=1).numpy()

    expert = np.stack(expert_moves)
    seen, blind = first_moves(False), first_moves(True)
    out = {"task": task, "randomized": randomized, "scenes": scenes, "actions": actions, "seed": seed,
           "checkpoint": str(policy_dir), "expert_spread": _spread(expert)}
    for name, moves in (("policy", seen), ("blind", blind)):
        out[f"{name}_spread"] = _spread(moves)
        out[f"{name}_spread_ratio"] = out[f"{name}_spread"] / out["expert_spread"]
        out[f"{name}_cosine"] = float(_cosine(moves, expert).mean())
    return out


def main(argv: list[str] | None = None) -> None:
    from lerobot_evoscene.envs.tasks import TASK_NAMES

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, type=Path, help="a pretrained_model folder")
    p.add_argument("--task", required=True, choices=TASK_NAMES)
    p.add_argument("--randomized", action="store_true", help="Rand placements (the setting where vision matters)")
    p.add_argument("--scenes", type=int, default=40)
    p.add_argument("--actions", type=int, default=8, help="first actions of the chunk to compare")
    p.add_argument("--seed", type=int, default=5000, help="env seed of the first scene")
    p.add_argument("--resolution", type=int, default=96, help="camera resolution (the training data's)")
    p.add_argument("--msaa-samples", type=int, default=MSAA_SAMPLES, help="anti-aliasing samples (the training data's)")
    p.add_argument("--out", type=Path, default=None, help="also write the result as JSON here")
    a = p.parse_args(argv)
    if not (a.checkpoint / "config.json").is_file():
        p.error(f"--checkpoint {a.checkpoint} has no config.json; give a folder saved by save_pretrained "
                "(e.g. outputs/.../checkpoints/last/pretrained_model).")
    if a.scenes < 2 or a.actions < 1:
        p.error("--scenes must be >= 2 and --actions >= 1.")
    r = scene_sensitivity(a.checkpoint, a.task, a.randomized, a.scenes, a.actions, a.seed, a.resolution,
                          a.msaa_samples)
    print(f"scene sensitivity, {a.task} ({'Rand' if a.randomized else 'Clean'}), {a.scenes} scenes, first "
          f"{a.actions} actions' mean (x, y):")
    print(f"  expert spread {r['expert_spread']:.3f}")
    print(f"  policy spread {r['policy_spread']:.3f} ({r['policy_spread_ratio']:.2f}x expert), "
          f"cosine with expert {r['policy_cosine']:.2f}")
    print(f"  every view blanked: spread {r['blind_spread']:.3f} ({r['blind_spread_ratio']:.2f}x), "
          f"cosine {r['blind_cosine']:.2f}")
    if a.out:
        write_json(a.out, r)


if __name__ == "__main__":
    main()
