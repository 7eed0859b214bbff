"""benchmarks/cost_table.py measures every row it names with the peers' evidence-runner sizes."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import cost_table  # noqa: E402


def test_peer_sizes_come_from_the_evidence_rows():
    act = cost_table.build("act")
    assert act.config.pretrained_backbone_weights is None and act.config.chunk_size == cost_table.CHUNK
    assert act.config.dim_model == 128 and act.config.n_encoder_layers == 1
    diffusion = cost_table.build("diffusion")
    assert tuple(diffusion.config.down_dims) == (128, 256, 512) and diffusion.config.crop_shape == (84, 84)
    assert diffusion.config.n_obs_steps == 2 and diffusion.config.drop_n_last_frames == 0
    assert diffusion.config.noise_scheduler_type == "DDIM" and diffusion.config.num_inference_steps == 10


@pytest.mark.parametrize("row", ["evoscene", "evoscene_no_prefix"])
def test_a_row_reports_every_column(row):
    r = cost_table.measure_row(row, repeats=1)
    assert r["params"] > 0 and r["chunk_ms_batch1"] > 0 and r["train_step_s_batch8"] > 0
    assert 0 < r["deploy_ckpt_mib"] <= r["train_ckpt_mib"]
    assert r["peak_rss_mib_training"] >= r["peak_rss_mib_inference"] > 0


def test_the_views_lost_row_is_the_evidence_recipe_unrolled_over_the_camera_failure_span():
    policy = cost_table.build("evoscene_views_lost")
    m = policy.config.memory
    assert policy.config.train_prior_mode == "bptt" and m.bptt_chunks == cost_table.CAMERA_FAILURE_SPAN
    assert m.train_views_lost == 1.0 and m.hold_prior_when_blind and m.one_step_write_back
    assert m.scene_to_state and m.scene_to_keypoints and m.lost_view_recall_weight == 1.0
    assert policy.config.scratch.keypoint_presence and policy.config.loss_hooks == []
    assert policy.config.prior_mode == "recurrent"
    batch = cost_table.training_batch(policy)  # one unroll's sample, as lerobot-train windows it
    assert batch["observation.state"].shape[1] == m.bptt_chunks
    loss, _ = policy.forward(batch)
    assert loss.requires_grad
