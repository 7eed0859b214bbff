"""Does the teacher's 3D target at occluded_reach's decision step say where the covered marker lies?

    python benchmarks/privileged_teacher_probe.py [--episodes 240] [--heights 0.0005,0.015]

For each marker half-height (0.0005 m: a flat disc; 0.015 m: the task's puck), renders `--episodes` Rand
episodes of occluded_reach up to the decision step (the arm held still, as the expert holds it; the cover
has been down since the cue went out) and computes the sim-geometry teacher's 3D scene features of every
view there, once from the cameras' depth and once from the privileged depth (the simulator's scene without
the cover, `record_suite --privileged-teacher`). A ridge probe fitted on 75% of the episodes regresses the
marker's (x, y) relative to the cover from each feature set; the held-out error says how much of the hidden
fact the targets of L_pred and of the co-denoised scene carry at the decision (the task's success radius is
3 cm; predicting the mean is the baseline column). Renders are noise-free, so a linear probe finds even a
1 mm step; the last column says how large the step is in the loss's own units: the mean absolute change of
the per-token layer-normed target when the marker is taken away.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")


def scene_features(frame: dict, grid: int) -> torch.Tensor:
    """(V, T, C) sim-geometry 3D features of one teacher frame, views in order."""
    from lerobot_evoscene.teachers.sim_geometry import point_map_features

    return torch.stack([point_map_features(torch.from_numpy(f["depth"])[None], torch.from_numpy(f["intrinsics"])[None],
                                           torch.from_numpy(f["extrinsics"])[None], grid)[0]
                        for f in frame.values()])


def layer_normed(x: np.ndarray) -> np.ndarray:
    """Per-token LayerNorm over the feature axis, as L_pred compares targets (supervision.layer_norm_l1)."""
    return (x - x.mean(-1, keepdims=True)) / (x.std(-1, keepdims=True) + 1e-6)


def decision_features(half_height: float, episodes: int, seed: int) -> dict[str, np.ndarray]:
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv
    from lerobot_evoscene.envs.tasks import OccludedReachTask
    from lerobot_evoscene.teachers.base import TeacherGrid
    from lerobot_evoscene.configuration_evoscene import EvoSceneConfig

    grid = TeacherGrid.from_config(EvoSceneConfig()).scene_grid
    default = OccludedReachTask.puck_half_height
    OccludedReachTask.puck_half_height = half_height  # the scene is built from it in the env's constructor
    try:
        env = EvoSceneFetchEnv(task="occluded_reach", randomized=True)
    finally:
        OccludedReachTask.puck_half_height = default
    feats: dict[str, list[np.ndarray]] = {"cameras": [], "privileged": [], "privileged_without_marker": []}
    goals = []
    for s in range(seed, seed + episodes):
        env.reset(seed=s)
        task = env.task_obj
        for _ in range(task.decision_step):
            env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        for kind in ("cameras", "privileged"):
            feats[kind].append(scene_features(env.teacher_frame(privileged=kind == "privileged"), grid).numpy())
        env.scene.set_marker_xy("goal", task.goal_xy + 0.5)  # taken away: what the marker alone adds
        env.scene.forward()
        feats["privileged_without_marker"].append(scene_features(env.teacher_frame(privileged=True), grid).numpy())
        env.scene.set_marker_xy("goal", task.goal_xy)
        goals.append(task.goal_xy - task.cover_xy)
    env.close()
    return {"goal": np.array(goals), **{k: np.array(v) for k, v in feats.items()}}


def marker_effect(d: dict[str, np.ndarray]) -> tuple[float, float]:
    """How much the covered marker moves the privileged layer-normed target: the mean |difference| per target
    value over every token of every view, and in the token it moves most (per episode, averaged)."""
    diff = np.abs(layer_normed(d["privileged"]) - layer_normed(d["privileged_without_marker"]))  # (N, V, T, C)
    per_token = diff.mean(-1).reshape(len(diff), -1)
    return float(per_token.mean()), float(per_token.max(1).mean())


def ridge_probe_error_cm(x: np.ndarray, y: np.ndarray, train_frac: float = 0.75) -> tuple[float, float]:
    """Held-out mean Euclidean error (cm) of a ridge probe x -> y, its penalty picked on a split of the train
    part; and the error of predicting the train mean."""
    n = len(x)
    cut = int(n * train_frac)
    mu, sd = x[:cut].mean(0), x[:cut].std(0) + 1e-8
    z = (x - mu) / sd

    def fit(zt, yt, alpha):
        a = zt.T @ zt + alpha * np.eye(zt.shape[1])
        return np.linalg.solve(a, zt.T @ (yt - yt.mean(0))), yt.mean(0)

    def err(w, b, zs, ys):
        return float(np.linalg.norm(zs @ w + b - ys, axis=1).mean() * 100)

    inner = int(cut * 0.75)
    alphas = [10.0**k for k in range(-2, 6)]
    best = min(alphas, key=lambda a: err(*fit(z[:inner], y[:inner], a), z[inner:cut], y[inner:cut]))
    w, b = fit(z[:cut], y[:cut], best)
    return err(w, b, z[cut:], y[cut:]), float(np.linalg.norm(y[cut:] - y[:cut].mean(0), axis=1).mean() * 100)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=240)
    p.add_argument("--heights", default="0.0005,0.015", help="marker half-heights in metres, comma-separated")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    print(f"occluded_reach Rand, {a.episodes} episodes, features at the decision step; "
          f"probe: ridge, {int(a.episodes * 0.75)} train / {a.episodes - int(a.episodes * 0.75)} held out")
    print("| marker half-height | teacher depth | held-out error (cm) | predicting the mean (cm) | marker's effect on "
          "the layer-normed target: mean, most-moved token |")
    print("|---|---|---|---|---|")
    for h in map(float, a.heights.split(",")):
        t0 = time.time()
        d = decision_features(h, a.episodes, a.seed)
        for kind in ("cameras", "privileged"):
            e, base = ridge_probe_error_cm(d[kind].reshape(len(d[kind]), -1), d["goal"])
            effect = "%.4f, %.3f" % marker_effect(d) if kind == "privileged" else "0 (hidden)"
            print(f"| {h:g} m | {kind} | {e:.2f} | {base:.2f} | {effect} |")
        print(f"(rendered in {time.time() - t0:.0f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()
