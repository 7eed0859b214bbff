"""What real-time-chunking guidance does to the co-denoised scene tokens (and to the actions it targets).

    python benchmarks/rtc_scene_guidance.py --checkpoint CKPT --task reach --randomized [--scenes 20] \
        [--executed 4] [--horizon 8] [--out benchmarks/results/rtc_scene_guidance.json]

Per scene (env seeds from --seed): the first chunk from the reset observation, `--executed` of its actions run
in the simulator, then the second chunk from the new observation, once without guidance and once guided by
the first chunk's left-over (LeRobot's RTCProcessor, inference delay 1..3). Both start from the same prior and
the same noise, so every difference is the guidance's. Reported, averaged over scenes:
- actions: mean |a - left-over| over the delayed steps, guided and free (guidance should shrink it);
- scene: ||ẑ_guided - ẑ_free|| / ||ẑ_free|| per key frame, beside the same ratio between two different scenes
  (how far the scene tokens move when the world differs), for scale.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot_evoscene.tools.result_file import write_json  # noqa: E402  (after the rendering backend is set)


def main() -> None:
    import gymnasium as gym
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.policies.rtc.configuration_rtc import RTCConfig

    from lerobot_evoscene.envs.registration import GYM_IDS
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
    from lerobot_evoscene.tools.diagnostics import policy_batch

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--task", default="reach")
    p.add_argument("--randomized", action="store_true")
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--executed", type=int, default=4)
    p.add_argument("--horizon", type=int, default=8)
    p.add_argument("--seed", type=int, default=5000)
    p.add_argument("--resolution", type=int, default=96)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()

    policy = EvoScenePolicy.from_pretrained(args.checkpoint)
    policy.config.rtc_config = RTCConfig(execution_horizon=args.horizon)
    policy.init_rtc_processor()
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(args.checkpoint))
    env = gym.make(GYM_IDS[args.task], resolution=args.resolution, randomized=args.randomized)
    g = torch.Generator().manual_seed(0)
    cfg = policy.config
    noise = (torch.randn(1, cfg.chunk_size, policy.action_dim, generator=g),
             torch.randn(1, policy.model.num_scene_frames, cfg.n_prior_slots, policy.model.hidden_size, generator=g))
    scenes = []
    state = policy._scene_state
    commit = state.commit

    def recording(ticket, scene, actions, rescene=None):
        scenes.append(scene)
        return commit(ticket, scene, actions, rescene)

    state.commit = recording

    def batch_of(obs):
        return policy_batch(pre, env, obs)

    delays = (1, 2, 3)
    rows = {d: {"act_guided": [], "act_free": [], "scene_rel": []} for d in delays}
    second_scenes = []
    with torch.no_grad():  # RTC guidance needs autograd (not inference_mode)
        for i in range(args.scenes):
            obs, _ = env.reset(seed=args.seed + i)
            b0 = batch_of(obs)
            policy.reset()
            first = policy.predict_action_chunk(b0, noise=noise)
            for a in post(first)[0, : args.executed]:
                obs, *_ = env.step(a.numpy())
            b1 = batch_of(obs)
            left = first[0, args.executed: args.executed + args.horizon]

            def second(**kw):
                policy.reset()
                policy.predict_action_chunk(b0, noise=noise)
                out = policy.predict_action_chunk(b1, noise=noise, executed_steps=args.executed, **kw)[0]
                return out, scenes[-1][0]

            free_a, free_z = second()
            second_scenes.append(free_z)
            for d in delays:
                a, z = second(inference_delay=d, prev_chunk_left_over=left)
                rows[d]["act_guided"].append(float((a[:d] - left[:d]).abs().mean()))
                rows[d]["act_free"].append(float((free_a[:d] - left[:d]).abs().mean()))
                rows[d]["scene_rel"].append(((z - free_z).flatten(1).norm(dim=1)
                                             / free_z.flatten(1).norm(dim=1)).tolist())
    env.close()
    across = [((second_scenes[i] - second_scenes[i + 1]).flatten(1).norm(dim=1)
               / second_scenes[i].flatten(1).norm(dim=1)).tolist() for i in range(len(second_scenes) - 1)]
    result = {"checkpoint": str(args.checkpoint), "task": args.task, "randomized": args.randomized,
              "scenes": args.scenes, "executed": args.executed, "horizon": args.horizon,
              "key_frame_offsets": list(cfg.key_frame_offsets),
              "scene_rel_between_scenes": np.mean(across, axis=0).round(4).tolist(),
              "by_delay": {str(d): {"action_err_guided": round(float(np.mean(r["act_guided"])), 4),
                                    "action_err_free": round(float(np.mean(r["act_free"])), 4),
                                    "scene_rel_change": np.mean(r["scene_rel"], axis=0).round(4).tolist()}
                           for d, r in rows.items()}}
    print(json.dumps(result, indent=2))
    if args.out:
        write_json(args.out, result)


if __name__ == "__main__":
    main()
