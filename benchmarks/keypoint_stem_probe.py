"""Can the keypoint stem localise reach's marker, or read remember_side's lamp colour, and how fast? A
supervised probe, no policy.

    python benchmarks/keypoint_stem_probe.py [--target marker|lamp] [--scenes 400] [--steps 600] [--gains 1,4]
        [--channels 32,16] [--lrs 3e-4] [--seeds 0] [--presence 0,1]

Renders `--scenes` Rand scenes (96 px): for `marker`, reach's head and external views, and the target is the
marker's (x, y); for `lamp`, remember_side's first frame (lamp lit) in every view, and the target is the
lamp's colour (red +1, blue -1). Then trains the KeypointStem of `lerobot_evoscene.model.visual_keypoints`
plus a linear read-out to regress the standardised target from the keypoints, on 80% of the scenes; prints
the held-out MSE (1.0 = predicting the mean) every 100 steps, and the stem's forward + backward time for one
training batch (8 samples x 3 views). Variants: the initial gain on the keypoint logits, the stem width, the
learning rate and the keypoints' presence channel (`keypoint_presence`).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

TASK_OF = {"marker": "reach", "lamp": "remember_side"}  # --target -> the suite task it renders


def render(target: str, scenes: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    import gymnasium as gym

    from lerobot_evoscene.envs.registration import GYM_IDS

    env = gym.make(GYM_IDS[TASK_OF[target]], resolution=96, randomized=True)
    imgs, goals = [], []
    for s in range(seed, seed + scenes):
        obs, _ = env.reset(seed=s)
        task = env.unwrapped.task_obj
        if target == "marker":
            imgs.append(np.stack([obs["pixels"][v] for v in ("head", "external")]))
            goals.append(task.goal_xy.copy())
        else:
            imgs.append(np.stack(list(obs["pixels"].values())))
            goals.append(np.array([1.0 if task.cue == "red" else -1.0]))
    env.close()
    x = torch.tensor(np.stack(imgs)).permute(0, 1, 4, 2, 3).float() / 255
    y = torch.tensor(np.stack(goals)).float()
    return x, (y - y.mean(0)) / y.std(0)


def stem_time(stem) -> float:
    x = torch.rand(24, 3, 96, 96)
    for _ in range(2):
        stem(x).sum().backward()
    t0 = time.perf_counter()
    for _ in range(5):
        stem(x).sum().backward()
    return (time.perf_counter() - t0) / 5


def train(x, y, gain: float, channels: int, lr: float, seed: int, steps: int, presence: bool,
          k: int = 16) -> tuple[float, list[tuple[int, float]]]:
    from lerobot_evoscene.model.visual_keypoints import KeypointStem

    torch.manual_seed(seed)
    stem = KeypointStem((3, 96, 96), k, channels, presence)
    with torch.no_grad():  # the stem applies KEYPOINT_LOGIT_GAIN; rescale to the variant's gain
        from lerobot_evoscene.model.visual_keypoints import KEYPOINT_LOGIT_GAIN

        stem.spatial_softmax.nets.weight.mul_(gain / KEYPOINT_LOGIT_GAIN)
    seconds = stem_time(stem)
    stem.zero_grad()
    head = torch.nn.Linear(x.shape[1] * k * stem.features, y.shape[1])
    opt = torch.optim.AdamW([*stem.parameters(), *head.parameters()], lr=lr)
    n_train = int(0.8 * len(x))
    g = torch.Generator().manual_seed(seed)
    rows = []
    for step in range(steps + 1):
        if step % 100 == 0:
            with torch.no_grad():
                kp = stem(x[n_train:].flatten(0, 1)).view(len(x) - n_train, -1)
                rows.append((step, ((head(kp) - y[n_train:]) ** 2).mean().item()))
        if step == steps:
            break
        idx = torch.randint(0, n_train, (8,), generator=g)
        loss = ((head(stem(x[idx].flatten(0, 1)).view(8, -1)) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return seconds, rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--target", choices=tuple(TASK_OF), default="marker")
    p.add_argument("--scenes", type=int, default=400)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--gains", default="1,4")
    p.add_argument("--channels", default="32,16")
    p.add_argument("--lrs", default="3e-4")
    p.add_argument("--seeds", default="0")
    p.add_argument("--presence", default="0", help="keypoint presence channel off (0) and/or on (1)")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    t0 = time.time()
    x, y = render(a.target, a.scenes, 20_000)
    what = "the marker (x, y)" if a.target == "marker" else "the lamp colour (red +1, blue -1)"
    print(f"rendered {a.scenes} {TASK_OF[a.target]} Rand scenes in {time.time() - t0:.0f} s; held-out MSE of {what} "
          "(1.0 = the mean), batch 8")
    for channels in (int(v) for v in a.channels.split(",")):
        for gain in (float(v) for v in a.gains.split(",")):
            for lr in (float(v) for v in a.lrs.split(",")):
                for seed in (int(v) for v in a.seeds.split(",")):
                    for presence in (bool(int(v)) for v in a.presence.split(",")):
                        seconds, rows = train(x, y, gain, channels, lr, seed, a.steps, presence)
                        print(f"channels {channels} gain {gain:g} lr {lr:g} seed {seed} presence {int(presence)} "
                              f"(stem fwd+bwd {seconds:.3f} s): " + "  ".join(f"{s}:{m:.3f}" for s, m in rows),
                              flush=True)


if __name__ == "__main__":
    main()
