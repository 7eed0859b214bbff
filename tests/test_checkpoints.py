"""Save/reload equality, deployment export without training-only heads, refusal of mismatched weights."""

import json

import pytest
import torch
from helpers import ACTION_DIM, STATE_DIM, fixed_noise, make_batch, tiny_config
from lerobot.processor import PolicyProcessorPipeline
from safetensors.torch import load_file

from lerobot_evoscene.modeling_evoscene import EvoSceneCheckpointError, EvoScenePolicy
from lerobot_evoscene.processor_evoscene import make_evoscene_pre_post_processors
from lerobot_evoscene.supervision.hooks import LossHook, register_loss_hook
from lerobot_evoscene.tools.export import export_deployment


@register_loss_hook("checkpoint_probe")
class ProbeHook(LossHook):
    """A training-only head registered from outside the package."""

    def __init__(self, config, dims):
        super().__init__(weight=0.5)
        self.head = torch.nn.Linear(dims.hidden_size, dims.hidden_size)

    def forward(self, ctx):
        return self.head(ctx.s_p).pow(2).mean(dim=(1, 2))


def stats():
    return {
        "observation.state": {"mean": torch.zeros(STATE_DIM), "std": torch.ones(STATE_DIM)},
        "action": {"mean": torch.zeros(ACTION_DIM), "std": torch.ones(ACTION_DIM) * 2},
    }


def actions_of(policy, batch):
    policy.reset()
    return policy.predict_action_chunk(batch, noise=fixed_noise(policy, 2))


def save_full(tmp_path, cfg):
    torch.manual_seed(0)
    policy = EvoScenePolicy(cfg)
    with torch.no_grad():  # make the weights differ from a fresh init
        for p in policy.parameters():
            p.add_(0.01 * torch.randn_like(p))
    policy.eval()
    src = tmp_path / "pretrained_model"
    policy.save_pretrained(src)
    pre, post = make_evoscene_pre_post_processors(cfg, stats())
    pre.save_pretrained(src)
    post.save_pretrained(src)
    return policy, src


def test_save_and_reload_give_the_same_actions(tmp_path):
    cfg = tiny_config(loss_hooks=["checkpoint_probe"])
    policy, src = save_full(tmp_path, cfg)
    batch = make_batch(cfg, with_actions=False)
    before = actions_of(policy, batch)
    loaded = EvoScenePolicy.from_pretrained(src)
    assert list(loaded.loss_hooks) == ["checkpoint_probe"]
    torch.testing.assert_close(actions_of(loaded, batch), before)
    for k, v in policy.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[k], v)
    assert (src / "tokenizer" / "tokenizer.json").is_file()


def test_processor_round_trip_tokenizes_identically(tmp_path):
    cfg = tiny_config()
    _, src = save_full(tmp_path, cfg)
    pre, _ = make_evoscene_pre_post_processors(cfg, stats())
    reloaded = PolicyProcessorPipeline.from_pretrained(src, config_filename="policy_preprocessor.json")
    raw = make_batch(cfg, with_actions=False)
    raw = {k: v for k, v in raw.items() if not k.startswith("observation.language")}
    raw["task"] = ["stack the red block on the blue one", "push"]
    a, b = pre(dict(raw)), reloaded(dict(raw))
    assert torch.equal(a["observation.language.tokens"], b["observation.language.tokens"])
    assert torch.equal(a["observation.state"], b["observation.state"])
    names = [s["registry_name"] for s in json.loads((src / "policy_preprocessor.json").read_text())["steps"]]
    for required in ("normalizer_processor", "device_processor", "rename_observations_processor", "evoscene_tokenizer"):
        assert required in names


def test_deployment_export_drops_training_heads_and_keeps_actions(tmp_path, caplog):
    cfg = tiny_config(loss_hooks=["checkpoint_probe"])
    policy, src = save_full(tmp_path, cfg)
    batch = make_batch(cfg, with_actions=False)
    before = actions_of(policy, batch)
    with caplog.at_level("INFO"):
        dst = export_deployment(src, tmp_path / "deploy")
    assert "Left out training-only heads ['checkpoint_probe']" in caplog.text
    full_keys, deploy_keys = set(load_file(src / "model.safetensors")), set(load_file(dst / "model.safetensors"))
    assert any(k.startswith("loss_hooks.") for k in full_keys)
    assert not any(k.startswith("loss_hooks.") for k in deploy_keys)
    assert deploy_keys == full_keys - {k for k in full_keys if k.startswith("loss_hooks.")}
    assert (dst / "model.safetensors").stat().st_size < (src / "model.safetensors").stat().st_size
    assert json.loads((dst / "config.json").read_text())["loss_hooks"] == []
    for f in ("policy_preprocessor.json", "policy_postprocessor.json", "README.md", "tokenizer/tokenizer.json"):
        assert (dst / f).is_file(), f
    deployed = EvoScenePolicy.from_pretrained(dst)
    assert len(deployed.loss_hooks) == 0
    torch.testing.assert_close(actions_of(deployed, batch), before)
    with pytest.raises(FileExistsError):
        export_deployment(src, dst)


def test_incompatible_checkpoint_is_refused_not_randomised(tmp_path):
    _, src = save_full(tmp_path, tiny_config())
    other = tiny_config(vlm_intermediate_size=96)  # another MLP width -> different parameter shapes
    with pytest.raises(EvoSceneCheckpointError, match="refusing to use random weights"):
        EvoScenePolicy.from_pretrained(src, config=other)
    deeper = tiny_config(vlm_num_layers=3)  # extra layers would be missing from the file
    with pytest.raises(EvoSceneCheckpointError, match="missing"):
        EvoScenePolicy.from_pretrained(src, config=deeper)


def test_training_noise_stream_resumes_from_a_training_checkpoint(tmp_path):
    cfg = tiny_config()
    torch.manual_seed(0)
    policy = EvoScenePolicy(cfg)
    policy.train()
    batch = make_batch(cfg)
    policy.forward(batch)  # advance the noise stream
    policy.save_pretrained(tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "training_noise_state.safetensors").is_file()
    expected, _ = policy.forward(batch)
    loaded = EvoScenePolicy.from_pretrained(tmp_path / "ckpt")
    loaded.train()
    resumed, _ = loaded.forward(batch)
    torch.testing.assert_close(resumed, expected)
    loaded.eval()
    loaded.save_pretrained(tmp_path / "deploy")  # eval-mode saves (exports) carry no training state
    assert not (tmp_path / "deploy" / "training_noise_state.safetensors").exists()
