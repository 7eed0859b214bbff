"""Checkpoints are safetensors only; no pickle loading, no remote code, no network."""

import re
import socket
from pathlib import Path

import pytest
import torch
from helpers import make_batch, tiny_config

SRC = Path(__file__).parents[1] / "lerobot_evoscene"
FORBIDDEN = [r"torch\.load\(", r"\bpickle\b", r"trust_remote_code\s*=\s*True", r"\.bin\b", r"urllib|requests\."]


@pytest.mark.parametrize("pattern", FORBIDDEN)
def test_source_has_no_unsafe_loading(pattern):
    hits = [f"{p}:{i}" for p in SRC.rglob("*.py") for i, line in enumerate(p.read_text().splitlines(), 1)
            if re.search(pattern, line)]
    assert not hits, hits


def test_checkpoint_folder_holds_no_pickles(tmp_path):
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    EvoScenePolicy(tiny_config()).save_pretrained(tmp_path)
    suffixes = {p.suffix for p in tmp_path.rglob("*") if p.is_file()}
    assert suffixes <= {".json", ".safetensors", ".txt", ".md", ".jinja"}, suffixes


def test_build_train_and_sample_without_network(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError(f"network access attempted: {a}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
    from lerobot_evoscene.processor_evoscene import make_evoscene_pre_post_processors

    cfg = tiny_config()
    policy = EvoScenePolicy(cfg)
    make_evoscene_pre_post_processors(cfg, None)
    loss, _ = policy.forward(make_batch(cfg))
    loss.backward()
    with torch.no_grad():
        policy.select_action(make_batch(cfg, with_actions=False))
