"""Does the teacher's 3D target at occluded_reach's decision step say where the covered marker lies?

    python benchmarks/privileged_teacher_probe.py [--episodes 240] [--heights 0.0005,0.015]
    python benchmarks/privileged_teacher_probe.py --task remember_side --episodes 40 --heights 0.015,0.05,0.15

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


def scene_targets(teacher, env, privileged: bool) -> torch.Tensor:
    """(V, T, C): the sim-geometry teacher's 3D targets of the env's current frame, as training computes them
    from a recording (the recorder's teacher columns, then the teacher itself)."""
    from lerobot_evoscene.keys import VIEWS
    from lerobot_evoscene.data.record_suite import teacher_frame

    columns = {k: torch.from_numpy(v)[None] for k, v in teacher_frame(env.teacher_frame(privileged=privileged)).items()}
    return teacher.features(columns, [f"observation.images.{v}" for v in VIEWS])["scene"][0]


def decision_features(half_height: float, episodes: int, seed: int) -> dict[str, np.ndarray]:
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv
    from lerobot_evoscene.envs.tasks import OccludedReachTask
    from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
    from lerobot_evoscene.teachers.base import TeacherGrid, make_teacher

    teacher = make_teacher("sim_geometry", TeacherGrid.from_config(EvoSceneConfig()))
    task = OccludedReachTask()
    task.puck_half_height = half_height  # the env builds its scene from it
    env = EvoSceneFetchEnv(task=task, randomized=True)
    feats: dict[str, list[torch.Tensor]] = {"cameras": [], "privileged": [], "privileged_without_marker": []}
    goals = []
    for s in range(seed, seed + episodes):
        env.reset(seed=s)
        task = env.task_obj
        for _ in range(task.decision_step):
            env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        for kind in ("cameras", "privileged"):
            feats[kind].append(scene_targets(teacher, env, privileged=kind == "privileged"))
        env.scene.set_marker_xy("goal", task.goal_xy + 0.5)  # taken away: what the marker alone adds
        env.scene.forward()
        feats["privileged_without_marker"].append(scene_targets(teacher, env, privileged=True))
        env.scene.set_marker_xy("goal", task.goal_xy)
        goals.append(task.goal_xy - task.cover_xy)
    env.close()
    return {"goal": torch.from_numpy(np.array(goals)), **{k: torch.stack(v) for k, v in feats.items()}}


def marker_effect(d: dict[str, torch.Tensor]) -> tuple[float, float]:
    """How much the covered marker moves the privileged target under L_pred's per-token LayerNorm: the mean
    |difference| per target value over every token of every view, and in the token it moves most (per
    episode, averaged)."""
    from lerobot_evoscene.model.scene_prefix import standardize

    diff = (standardize(d["privileged"]) - standardize(d["privileged_without_marker"])).abs()  # (N, V, T, C)
    per_token = diff.mean(-1).flatten(1)
    return float(per_token.mean()), float(per_token.max(1).values.mean())


def named_pad_effect(half_height: float, episodes: int, seed: int) -> tuple[float, float]:
    """remember_side: how much the privileged teacher's post on the named pad moves the layer-normed 3D target
    at the first delay step (the lamp just out, pads hidden), against the cameras' target of the same frame:
    the mean |difference| per target value, and in the token it moves most (averaged over episodes)."""
    from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv
    from lerobot_evoscene.envs.tasks import RememberSideTask
    from lerobot_evoscene.model.scene_prefix import standardize
    from lerobot_evoscene.teachers.base import TeacherGrid, make_teacher

    teacher = make_teacher("sim_geometry", TeacherGrid.from_config(EvoSceneConfig()))
    task = RememberSideTask()
    task.raised_pad_half_height = half_height
    env = EvoSceneFetchEnv(task=task, randomized=True)
    means, most = [], []
    for s in range(seed, seed + episodes):
        env.reset(seed=s)
        for _ in range(env.task_obj.cue_steps + 1):
            env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        diff = (standardize(scene_targets(teacher, env, True)) - standardize(scene_targets(teacher, env, False)))
        per_token = diff.abs().mean(-1).flatten()
        means.append(float(per_token.mean()))
        most.append(float(per_token.max()))
    env.close()
    return float(np.mean(means)), float(np.mean(most))


def probe_error_cm(x: np.ndarray, y: np.ndarray, train_frac: float = 0.75) -> tuple[float, float]:
    """Held-out mean Euclidean error (cm) of scene_probe's ridge probe x -> y (one sample per episode, its
    strength picked on held-out training episodes), and the error of predicting the training mean."""
    from lerobot_evoscene.tools.scene_probe import fit_probe

    cut = int(len(x) * train_frac)
    probe = fit_probe(x[:cut], y[:cut], groups=np.arange(cut))
    error = np.linalg.norm(probe.predict(x[cut:]) - y[cut:], axis=1).mean()
    return float(error * 100), float(np.linalg.norm(y[cut:] - y[:cut].mean(0), axis=1).mean() * 100)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=240)
    p.add_argument("--heights", default="0.0005,0.015", help="marker half-heights in metres, comma-separated")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--task", default="occluded_reach", choices=["occluded_reach", "remember_side"],
                   help="remember_side: only the named pad's effect on the target, for each post half-height")
    a = p.parse_args(argv)
    if a.task == "remember_side":
        print(f"remember_side Rand, {a.episodes} episodes, the first delay step: the privileged post on the named "
              "pad against the cameras' target")
        print("| post half-height | effect on the layer-normed target: mean per value | in the most-moved token |")
        print("|---|---|---|")
        for h in map(float, a.heights.split(",")):
            mean, most = named_pad_effect(h, a.episodes, a.seed)
            print(f"| {h:g} m | {mean:.4f} | {most:.3f} |")
        return
    print(f"occluded_reach Rand, {a.episodes} episodes, features at the decision step; "
          f"probe: ridge, {int(a.episodes * 0.75)} train / {a.episodes - int(a.episodes * 0.75)} held out")
    print("| marker half-height | teacher depth | held-out error (cm) | predicting the mean (cm) | marker's effect on "
          "the layer-normed target: mean, most-moved token |")
    print("|---|---|---|---|---|")
    for h in map(float, a.heights.split(",")):
        t0 = time.time()
        d = decision_features(h, a.episodes, a.seed)
        for kind in ("cameras", "privileged"):
            e, base = probe_error_cm(d[kind].flatten(1).double().numpy(), d["goal"].numpy())
            effect = "%.4f, %.3f" % marker_effect(d) if kind == "privileged" else "0 (hidden)"
            print(f"| {h:g} m | {kind} | {e:.2f} | {base:.2f} | {effect} |")
        print(f"(rendered in {time.time() - t0:.0f} s)", file=sys.stderr)


if __name__ == "__main__":
    main()
