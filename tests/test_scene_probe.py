"""The s_p depth probe: ridge fit and scores, frames it reads, prior carry vs cold, end to end on a recording."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from lerobot_evoscene.tools import scene_probe  # noqa: E402
from lerobot_evoscene.tools.scene_probe import RidgeProbe, depth_errors, fit_probe, log_depth_grid  # noqa: E402


def test_ridge_probe_recovers_a_linear_map_and_prefers_weak_regularisation_there():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(300, 20)) * rng.uniform(0.1, 10, size=20)  # badly scaled features: standardized inside
    w = rng.normal(size=(20, 6))
    y = x @ w + 3.0
    probe = fit_probe(x, y, groups=np.repeat(np.arange(30), 10))
    assert probe.strength == min(scene_probe.RIDGE_STRENGTHS)
    assert np.abs(probe.predict(x) - y).max() < 0.05 * np.abs(y).max()
    noise_fit = RidgeProbe(100.0).fit(rng.normal(size=(300, 20)), y)  # features that carry nothing
    assert np.allclose(noise_fit.predict(x[:5]), y.mean(0), atol=0.2 * y.std())


def test_depth_scores():
    true = np.log(np.full((4, 2, 9), 2.0))
    perfect = depth_errors(true, true, ["head", "wrist"])
    assert perfect["mean"] == {"abs_rel": 0.0, "rmse_log": 0.0, "delta1": 1.0}
    off = depth_errors(true + np.log(1.5), true, ["head", "wrist"])  # 50% too far everywhere
    assert off["head"]["abs_rel"] == pytest.approx(0.5) and off["head"]["delta1"] == 0.0
    d = torch.tensor([[[1.0, 1.0], [4.0, 4.0]]])
    assert torch.allclose(log_depth_grid(d, 1), torch.log(torch.tensor([[2.0]])))  # geometric mean of the cell


@pytest.fixture(scope="module")
def recording_and_policy(tmp_path_factory):
    from lerobot_evoscene.data.record_suite import record_suite
    from lerobot_evoscene.tools import demo

    base = tmp_path_factory.mktemp("probe")
    root = record_suite(base / "reach", "local/reach", "reach", episodes=6, seed=0, resolution=32, randomized=True)
    args = demo.parse_args(["--chunk-size", "8", "--n-action-steps", "4", "--hooks",
                            "--policy-arg=--policy.image_size=56", "--policy-arg=--policy.scratch.vlm_num_layers=2",
                            "--policy-arg=--policy.num_inference_steps=2"])
    ckpt = demo.save_untrained(args, root, "local/reach", base / "policy")
    return root, ckpt


@pytest.mark.slow
def test_carry_changes_s_p_after_the_first_chunk_and_cold_never_carries(recording_and_policy):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_evoscene.data.video import video_backend
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    root, ckpt = recording_and_policy
    policy = EvoScenePolicy.from_pretrained(ckpt)
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    ds = LeRobotDataset("local/reach", root=root, video_backend=video_backend())
    first = int(ds.meta.episodes[0]["dataset_from_index"])
    second = int(ds.meta.episodes[1]["dataset_from_index"])
    # Episode 1 has more re-observation frames than episode 0 here: rows of different lengths run in step.
    frames = {0: [first, first + 4], 1: [second, second + 4, second + 8]}
    policy.config.prior_mode = "cold"
    states = scene_probe.collect_scene_states({"carry": (policy, True), "cold": (policy, False)}, pre, ds, frames)
    carried, cold = states["carry"], states["cold"]
    assert set(carried) == set(cold) == {first, first + 4, second, second + 4, second + 8}
    for start in (first, second):  # both start from the learned first-chunk prior
        assert np.allclose(carried[start], cold[start], atol=1e-5)
    for later in (first + 4, second + 4, second + 8):  # the written-back key frame
        assert not np.allclose(carried[later], cold[later], atol=1e-4)
    again = scene_probe.collect_scene_states({"carry": (policy, True)}, pre, ds, frames)["carry"]
    assert all(np.array_equal(carried[f], again[f]) for f in carried)  # fixed noise: reproducible
    assert policy.config.prior_mode == "cold"  # the checkpoint's own setting is restored
    # The donor test: the carry itself is untouched; each frame also gets the chunk with the head view taken from
    # the other episode, from the own and from the other episode's prior.
    donor = scene_probe.collect_scene_states({"carry": (policy, True)}, pre, ds, frames, donor_view="head")
    assert all(np.array_equal(carried[f], donor["carry"][f]) for f in carried)
    own, other = donor["carry/own_view_replaced"], donor["carry/donor_view_replaced"]
    assert set(own) == set(other) == set(carried)
    for start in (first, second):  # every episode's first chunk starts from the same learned prior
        assert np.allclose(own[start], other[start], atol=1e-6)
        assert not np.allclose(own[start], carried[start], atol=1e-4)  # but sees another episode's head frame
    for later in (first + 4, second + 4):  # carried priors differ between episodes: the donor's is not the own
        assert not np.allclose(own[later], other[later], atol=1e-4)



@pytest.mark.slow
def test_probe_end_to_end_scores_every_condition_on_held_out_episodes(recording_and_policy, tmp_path):
    root, ckpt = recording_and_policy
    out, fig = tmp_path / "probe.json", tmp_path / "probe.png"
    scene_probe.main(["--checkpoint", str(ckpt), "--dataset-root", str(root), "--repo-id", "local/reach",
                      "--grid", "4", "--held-out", "0.34", "--out", str(out), "--figure", str(fig),
                      "--donor-view", "wrist"])
    r = json.loads(out.read_text())
    d = r["donor_view_test"]
    assert d["view"] == "wrist" and d["own_vs_donor"]["episodes"] == 2
    assert d["own_vs_donor"]["won"] + d["own_vs_donor"]["lost"] <= 2 and 0 < d["own_vs_donor"]["sign_test_p"] <= 1
    assert d["own_vs_donor"]["abs_rel_margin"] == pytest.approx(
        d["donor_view_replaced"]["abs_rel"] - d["own_view_replaced"]["abs_rel"])
    assert (r["train_episodes"], r["held_out_episodes"]) == (4, 2)
    assert set(r["results"]) == {"recurrent", "cold", "random_init", "mean_depth"}
    for res in r["results"].values():
        assert set(res["mean"]) == {"abs_rel", "rmse_log", "delta1"}
        assert all(np.isfinite(v) for v in res["mean"].values())
    assert r["results"]["recurrent"]["features"] == 8 * 128  # n_prior_slots x hidden: s_p and nothing else
    assert open(fig, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_probe_refuses_a_recording_without_teacher_depth(recording_and_policy, tmp_path):
    from lerobot_evoscene.data.record_suite import record_suite

    _, ckpt = recording_and_policy
    bare = record_suite(tmp_path / "bare", "local/bare", "reach", episodes=1, resolution=32, teacher=False)
    with pytest.raises(ValueError, match="no teacher depth to probe against.*without --no-teacher"):
        scene_probe.scene_depth_probe(ckpt, bare, "local/bare")
