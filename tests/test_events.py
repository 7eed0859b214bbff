"""Scheduled scene events: the string syntax, each event kind at its step (and nothing before), the env config."""

from __future__ import annotations

import os
from dataclasses import dataclass

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from lerobot.envs.configs import EnvConfig  # noqa: E402

from lerobot_evoscene.keys import VIEWS  # noqa: E402
from lerobot_evoscene.envs import EvoSceneFetchEnvConfig  # noqa: E402
from lerobot_evoscene.envs.events import OCCLUDER, Event, format_events, parse_events  # noqa: E402
from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv  # noqa: E402

@dataclass
class EvalEnv:
    """The `env` part of lerobot-eval's pipeline config, parsed the same way."""

    env: EnvConfig


RES = 64
STEPS = 5
AT = 2  # the step every event below fires at
SEED = 4


def rollout(events: str = "") -> tuple[EvoSceneFetchEnv, list[dict]]:
    """Zero actions on `reach`; per observation: pixels, agent_pos, the marker's and the cover's state."""
    env = EvoSceneFetchEnv("reach", resolution=RES, events=events)
    obs, _ = env.reset(seed=SEED)
    out = []
    for t in range(STEPS + 1):
        rec = {"pixels": obs["pixels"], "agent_pos": obs["agent_pos"], "goal_xy": env.scene.object_xy("goal"),
               "goal_alpha": float(env.scene.model.geom("goal").rgba[3])}  # fmt: skip
        if OCCLUDER in env.scene.spec.object_names():
            rec["cover"] = (env.scene.object_xy(OCCLUDER), float(env.scene.model.geom(OCCLUDER).rgba[3]))
        out.append(rec)
        if t < STEPS:
            obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    return env, out


@pytest.fixture(scope="module")
def baseline():
    env, out = rollout()
    env.close()
    return out


def same_pixels(a: dict, b: dict, views=VIEWS) -> bool:
    return all(np.array_equal(a["pixels"][v], b["pixels"][v]) for v in views)


def test_no_events_by_default(baseline):
    env = EvoSceneFetchEnv("reach", resolution=RES)
    assert env.events == () and OCCLUDER not in env.scene.spec.object_names()
    env.reset(seed=SEED)
    assert env.episode_events.events == ()
    env.close()


@pytest.mark.parametrize(
    "kind, events",
    [
        ("hide", f"hide:goal@{AT}"),
        ("show", f"hide:goal@0;show:goal@{AT}"),
        ("move", f"move:goal:0.05,-0.03@{AT}"),
        ("occlude", f"occlude:goal@{AT}"),
        ("drop_view", f"drop_view:wrist@{AT}"),
        ("drop_views", f"drop_views@{AT}"),
    ],
)
def test_each_event_changes_its_target_at_its_step_and_nothing_before(baseline, kind, events):
    env, out = rollout(events)
    env.close()
    for t, (r, b) in enumerate(zip(out, baseline, strict=True)):
        np.testing.assert_array_equal(r["agent_pos"], b["agent_pos"])  # events change the scene, not the robot
        before = t < AT
        if kind == "hide":
            assert r["goal_alpha"] == (1.0 if before else 0.0)
            assert same_pixels(r, b) == before, (events, t)
        elif kind == "show":
            assert r["goal_alpha"] == (0.0 if before else 1.0)
            assert same_pixels(r, b) == (not before), (events, t)
        elif kind == "move":
            np.testing.assert_allclose(r["goal_xy"], b["goal_xy"] + (0 if before else np.array([0.05, -0.03])))
            assert same_pixels(r, b) == before, (events, t)
        elif kind == "occlude":
            xy, alpha = r["cover"]
            assert alpha == (0.0 if before else 1.0)
            if not before:
                np.testing.assert_allclose(xy, r["goal_xy"])
                assert r["goal_alpha"] == 1.0  # still there, unseen
            assert same_pixels(r, b) == before, (events, t)
        elif kind == "drop_view":
            assert same_pixels(r, b, ("head", "external"))
            assert (r["pixels"]["wrist"].max() == 0) == (not before), t
        elif kind == "drop_views":
            assert all((r["pixels"][v].max() == 0) == (not before) for v in VIEWS), t
            assert before or not same_pixels(r, b)


def test_render_shows_what_the_cameras_see_and_the_next_episode_starts_clean():
    env = EvoSceneFetchEnv("reach", resolution=RES, events="drop_views@0;hide:goal@1;move:goal:0.05,0.0@1")
    env.reset(seed=0)
    env.step(np.zeros(4, dtype=np.float32))
    assert env.render().std() > 5  # views dropped for the policy, not for eval videos
    moved = env.scene.object_xy("goal")
    env.reset(seed=0)  # the schedule replays from a fresh scene: nothing carries over
    assert env.scene.model.geom("goal").rgba[3] == 1.0
    np.testing.assert_allclose(env.scene.object_xy("goal"), moved - [0.05, 0.0])
    env.close()


def test_syntax_round_trip_and_order():
    text = "occlude:goal:0.01,-0.02@8; drop_view:wrist@20 ;hide:cue@0;drop_views@30;move:goal:0.05,-0.02@4;show:cue@3"
    events = parse_events(text)
    assert [e.step for e in events] == [0, 3, 4, 8, 20, 30]
    assert events[2] == Event(4, "move", "goal", (0.05, -0.02))
    assert parse_events(format_events(events)) == events
    assert format_events(events).startswith("hide:cue@0;show:cue@3;move:goal:0.05,-0.02@4")
    assert all(Event.from_dict(e.to_dict()) == e for e in events)
    assert parse_events("") == () == parse_events(None) == parse_events(" ; ")


@pytest.mark.parametrize(
    "bad, why",
    [
        ("hide:goal", "not of the form"),
        ("fly:goal@3", "unknown kind 'fly'"),
        ("hide:goal@x", "unknown timeline point 'x'"),
        ("hide:goal@cue+x", "the step 'cue\\+x' is not an int"),
        ("hide:goal@-1", "not of the form|the step must be >= 0"),
        ("hide@3", "hide needs a target"),
        ("drop_views:wrist@3", "drop_views takes no target"),
        ("drop_view:top@3", r"unknown view 'top'"),
        ("move:goal@3", "move needs a non-zero DX,DY"),
        ("move:goal:a,b@3", "not DX,DY in metres"),
        ("hide:goal:0.1,0@3", "hide takes no offset"),
    ],
)
def test_bad_schedules_name_the_field_and_the_syntax(bad, why):
    with pytest.raises(ValueError, match=rf"--env.events: cannot read .*({why}).*expected events separated by ';'"):
        EvoSceneFetchEnvConfig(task="reach", events=bad)


def test_unknown_object_is_refused_when_the_env_is_built_with_the_objects():
    msg = r"--env.events.*'hide:block_red@3' names no object of task 'reach'.*\['goal'\]"
    with pytest.raises(ValueError, match=msg):
        EvoSceneFetchEnv("reach", resolution=16, events="hide:block_red@3")
    with pytest.raises(ValueError, match="--env.reobserve_steps must be a positive int"):
        EvoSceneFetchEnvConfig(task="remember_side", reobserve_steps=0)


def test_env_config_keys_build_the_env_like_lerobot_eval():
    """`lerobot-eval --env.*` parsing (draccus) down to the vector env the eval loop steps."""
    import draccus

    args = ["--env.type=evoscene_fetch", "--env.task=remember_side", "--env.resolution=32",
            "--env.events=drop_view:wrist@2;drop_views@40", "--env.reobserve_steps=8"]  # fmt: skip
    cfg = draccus.parse(EvalEnv, args=args).env
    assert isinstance(cfg, EvoSceneFetchEnvConfig)
    assert cfg.events == "drop_view:wrist@2;drop_views@40" and cfg.reobserve_steps == 8
    assert cfg.gym_kwargs["events"] == cfg.events and cfg.gym_kwargs["reobserve_steps"] == 8
    vec = cfg.create_envs(n_envs=1)["remember_side"][0]
    obs, _ = vec.reset(seed=[0])
    env = vec.envs[0].unwrapped
    assert env.task_obj.period == 8 and env.task_obj.cue_steps % 8 == 0
    # The configured events join the task's own (the cue going out, the pads appearing), in step order.
    fired = env.episode_events.events
    assert sorted(str(e) for e in fired) == sorted(
        ["drop_view:wrist@2", "drop_views@40", *(str(e) for e in env.task_obj.events())])
    assert f"hide:cue@{env.task_obj.cue_steps}" in [str(e) for e in fired]
    assert [e.step for e in fired] == sorted(e.step for e in fired)
    for t in range(3):
        assert (obs["pixels"]["wrist"].max() == 0) == (t >= 2)
        obs, *_ = vec.step(np.zeros((1, 4), dtype=np.float32))
    vec.close()


@pytest.mark.slow
def test_lerobot_eval_runs_a_memory_task_with_scheduled_events(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    out = tmp_path / "eval"
    cmd = [
        str(Path(sys.executable).parent / "lerobot-eval"), "--env.type=evoscene_fetch", "--env.task=remember_side",
        "--env.events=drop_view:wrist@2;move:pad_left:0.0,0.02@3", "--env.reobserve_steps=4",
        "--env.episode_length=8", "--env.resolution=32", "--eval.n_episodes=1", "--eval.batch_size=1",
        "--policy.type=act", "--policy.device=cpu", "--policy.pretrained_backbone_weights=null",
        "--policy.push_to_hub=false", f"--output_dir={out}",
    ]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"}, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert json.loads((out / "eval_info.json").read_text())["overall"]["n_episodes"] == 1


def test_steps_counted_from_a_memory_tasks_timeline():
    """`drop_views@cue` blinds every view from the step the cue goes out, whatever cue length the episode drew;
    `show:cue@cue` keeps the cue in view (the ceiling's schedule); both round-trip through the string form."""
    events = parse_events("drop_views@cue;show:cue@cue;hide:pad_left@decision+2")
    assert parse_events(format_events(events)) == events and all(Event.from_dict(e.to_dict()) == e for e in events)
    seen = set()
    for seed in range(4):
        env = EvoSceneFetchEnv("remember_side", resolution=RES, randomized=True, events="drop_views@cue;show:cue@cue")
        obs, _ = env.reset(seed=seed)
        cue, decision = env.task_obj.cue_steps, env.task_obj.decision_step
        seen.add(cue)
        lamp = np.flatnonzero(env.scene.model.geom_bodyid == env.scene.model.body("cue").id)
        for t in range(1, decision + 1):
            obs, *_ = env.step(np.zeros(4, dtype=np.float32))
            assert all((obs["pixels"][v].max() == 0) == (t >= cue) for v in VIEWS), (seed, t, cue)
            assert (env.scene.model.geom_rgba[lamp, 3] > 0).all(), (seed, t)  # shown again at the hide's step
        # The recorder's schedule is the episode's, with absolute steps.
        assert {str(e) for e in env.episode_events.events} >= {f"drop_views@{cue}", f"show:cue@{cue}"}
        env.close()
    assert len(seen) > 1  # Rand drew different cue lengths, and the events followed them


def test_a_timeline_step_on_a_task_without_one_is_refused():
    with pytest.raises(ValueError, match="'cue' point of a memory task's timeline"):
        EvoSceneFetchEnv("reach", resolution=RES, events="drop_views@cue")
