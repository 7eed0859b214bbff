"""The main job end to end at the smallest sizes: the same pipeline the README's first command runs."""

import json

import pytest

from lerobot_evoscene.tools import demo

pytestmark = pytest.mark.slow


def test_demo_pipeline_smallest(tmp_path):
    out = tmp_path / "demo"
    summary = demo.main([
        "--out", str(out), "--task", "reach", "--episodes", "5", "--resolution", "64", "--steps", "2",
        "--batch-size", "2", "--chunk-size", "8", "--n-action-steps", "8", "--eval-episodes", "1",
        "--policy-arg=--policy.image_size=56", "--policy-arg=--policy.scratch.vlm_num_layers=2",
        "--policy-arg=--policy.num_inference_steps=2",
    ])
    assert summary == json.loads((out / "summary.json").read_text())
    art = summary["artifacts"]
    # Paths are relative to the output folder, so a committed or moved demo folder stays readable.
    assert not any(str(v).startswith("/") for v in [*art.values(), *art["figures"]])
    for key in ("eval_info", "blind_eval_info", "untrained_eval_info"):
        assert json.loads((out / art[key]).read_text())["overall"]["n_episodes"] == 1
    assert {"success_trained_pc", "success_blind_pc", "success_untrained_pc"} <= set(summary)
    blind_log = (out / "logs" / "eval_blind.log").read_text()
    assert "--env.view_dropout=1.0" in blind_log.splitlines()[0]
    # Every evaluation renders as the demonstrations were recorded (the demo's faster, non-anti-aliased default).
    for name in ("trained", "blind", "untrained"):
        assert "--env.msaa_samples=0" in (out / "logs" / f"eval_{name}.log").read_text().splitlines()[0]
    assert summary["msaa_samples"] == 0
    assert list((out / "eval_trained" / "videos").rglob("*.mp4"))
    deploy = out / "deploy"
    for f in ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json", "README.md"):
        assert (deploy / f).is_file(), f
    assert "## Evaluation" in (deploy / "README.md").read_text()
    assert len(summary["action_from_reloaded_export"]) == 4
    pngs = [str(out / p) for p in art["figures"]]
    assert any(p.endswith("trajectory.png") for p in pngs) and any(p.endswith("scene_depth.png") for p in pngs)
    assert any(p.endswith("scene_depth_probe.png") for p in pngs)
    probe = json.loads((out / art["scene_depth_probe"]).read_text())
    assert set(summary["scene_depth_probe_abs_rel"]) == set(probe["results"]) == {
        "recurrent", "cold", "random_init", "mean_depth"}
    for p in pngs:
        assert open(p, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
