"""The ablation presets are the paper's rows, and the no-scene-prefix row is a plain VLA with no scene state."""

import json
from pathlib import Path

import draccus
import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config
from lerobot.configs.train import TrainPipelineConfig

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.model.masks import LANGUAGE, OBS_SLOT, PRIOR_SLOT
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

CONFIGS = Path(__file__).parents[1] / "policy_configs"

# (scene prefix, L_rep & L_pred, L_geo, recurrent prior at inference) per preset. RoboTwin-5Task's additive rows
# (Table "Ablation study"): LingBot-VLA = lingbot_vla, baseline, + rep & pred = rep_pred, + geo = rep_pred_geo,
# + recurrent prior-on = full (the rep_pred_geo recipe evaluated with the prior on). LIBERO's factorial
# table: the eight combinations of the last three switches, all with the scene prefix.
ROWS = {
    "ablation_lingbot_vla.json": (False, False, False, False),
    "ablation_baseline.json": (True, False, False, False),
    "ablation_rep_pred.json": (True, True, False, False),
    "ablation_geo.json": (True, False, True, False),
    "ablation_prior.json": (True, False, False, True),
    "ablation_rep_pred_geo.json": (True, True, True, False),
    "ablation_rep_pred_prior.json": (True, True, False, True),
    "ablation_geo_prior.json": (True, False, True, True),
    "ablation_full.json": (True, True, True, True),
}


def parse(name):
    return draccus.parse(TrainPipelineConfig, config_path=str(CONFIGS / name), args=["--dataset.repo_id=local/x"]).policy


def test_every_ablation_preset_is_a_paper_row():
    assert {p.name for p in CONFIGS.glob("ablation_*.json")} == set(ROWS)
    for name, (prefix, rep_pred, geo, prior) in ROWS.items():
        p = parse(name)
        hooks = set(p.loss_hooks)
        assert p.scene_prefix is prefix, name
        assert ({"rep", "pred"} <= hooks) is rep_pred and not ({"rep", "pred"} & hooks and not rep_pred), name
        assert ("geo" in hooks) is geo, name
        assert (p.prior_mode == "recurrent") is prior, name
        assert p.train_prior_mode == "cold", name  # the rows differ only in the switches above
    # "+ recurrent prior-on" trains exactly what "+ geo" trains: one checkpoint, evaluated twice.
    a, b = parse("ablation_rep_pred_geo.json"), parse("ablation_full.json")
    assert {k: v for k, v in vars(a).items() if k != "prior_mode"} == {k: v for k, v in vars(b).items()
                                                                      if k != "prior_mode"}


def plain_vla():
    torch.manual_seed(0)
    p = EvoScenePolicy(tiny_config(scene_prefix=False, scene_tokens=False, prior_mode="cold"))
    p.eval()
    return p


def test_without_scene_prefix_there_is_no_scene_state():
    p = plain_vla()
    keys = set(p.state_dict())
    assert not any(k.startswith("model.scene_prefix.") for k in keys)
    assert p.model.n_scene_tokens == 0 and p.model.first_chunk_prior(2) is None
    batch = make_batch(p.config, with_actions=False)
    inp = p._inputs(batch, training=False)
    prefix = p.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, None)
    # The prefix is [images, language]: the language segment ends the sequence, no slots follow.
    assert prefix.layout.span(LANGUAGE).stop == prefix.layout.length
    assert prefix.layout.span(OBS_SLOT, 0).stop - prefix.layout.span(OBS_SLOT, 0).start == 0
    assert prefix.layout.span(PRIOR_SLOT).stop - prefix.layout.span(PRIOR_SLOT).start == 0
    with torch.no_grad():
        a1 = torch.stack([p.select_action(batch, noise=fixed_noise(p, 2)) for _ in range(p.config.n_action_steps)], 1)
        second = p.predict_action_chunk(make_batch(p.config, seed=5, with_actions=False), noise=fixed_noise(p, 2))
    assert a1.shape == (2, p.config.n_action_steps, 4) and torch.isfinite(a1).all()
    assert p.scene_prior is None
    p.reset()
    with torch.no_grad():  # nothing is carried: the second chunk is the same without the first
        torch.testing.assert_close(
            p.predict_action_chunk(make_batch(p.config, seed=5, with_actions=False), noise=fixed_noise(p, 2)), second)


def test_without_scene_prefix_it_trains_and_reloads(tmp_path):
    p = plain_vla()
    p.train()
    loss, logs = p.forward(make_batch(p.config))
    loss.backward()
    assert torch.isfinite(loss) and logs["scene_fm"] == 0.0
    p.eval()
    p.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["scene_prefix"] is False
    q = EvoScenePolicy.from_pretrained(tmp_path)
    batch = make_batch(p.config, with_actions=False)
    with torch.no_grad():
        torch.testing.assert_close(q.predict_action_chunk(batch, noise=fixed_noise(q, 2)),
                                   p.predict_action_chunk(batch, noise=fixed_noise(p, 2)))


@pytest.mark.parametrize("bad", [dict(), dict(scene_tokens=False), dict(scene_tokens=False, prior_mode="cold",
                                                                          loss_hooks=["rep"]),
                                 dict(scene_tokens=False, prior_mode="cold", train_prior_mode="warm")])
def test_without_scene_prefix_what_needs_the_slots_is_refused(bad):
    with pytest.raises(EvoSceneConfigError, match="scene_prefix"):
        tiny_config(scene_prefix=False, **bad)
