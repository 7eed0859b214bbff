"""Early re-planning on prior mismatch: off by default (one prefix pass per chunk), checks only at key frames
inside the executed horizon, keeps the chunk when the observation agrees, and re-plans from the predicted scene
at the step it checked when it does not."""

import sys
from pathlib import Path

import pytest
import torch
from helpers import fixed_noise, make_batch, tiny_config

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

STEPS = 8  # n_action_steps of the tiny config; key frames at 3, 6, 8


def rollout(threshold: float, prior_mode: str = "recurrent", steps: int = 2 * STEPS):
    torch.manual_seed(0)
    p = EvoScenePolicy(tiny_config(replan_mismatch=threshold, prior_mode=prior_mode))
    p.eval()
    prefixes, chunks = [], []
    encode, plan = p.model.encode_prefix, p._plan

    def counting_encode(*a, **k):
        prefixes.append(len(chunks))
        return encode(*a, **k)

    def counting_plan(*a, **k):
        chunks.append(k.get("executed_steps"))
        return plan(*a, **k)

    p.model.encode_prefix, p._plan = counting_encode, counting_plan
    actions = [p.select_action(make_batch(p.config, b=2, seed=t, with_actions=False), noise=fixed_noise(p, 2))
               for t in range(steps)]
    return p, torch.stack(actions), prefixes, chunks


def test_off_by_default_one_prefix_pass_per_chunk():
    p, _, prefixes, chunks = rollout(0.0)
    assert p.config.inference.replan_mismatch == 0.0 and len(chunks) == 2 and len(prefixes) == 2
    assert p._replanner.check_at == {3, 6}  # the key frames before the queue runs dry


def test_an_agreeing_observation_keeps_the_chunk():
    _, off, _, off_chunks = rollout(0.0)
    p, high, prefixes, chunks = rollout(1e9)
    torch.testing.assert_close(high, off)  # same actions: nothing was re-planned
    assert chunks == off_chunks and p._replanner.replans == 0
    # Every chunk predicted its scenes (the first one too, from its cold start): checks at steps 3 and 6 of each.
    assert p._replanner.checks == 4 and len(prefixes) == 2 + 4


def test_a_disagreeing_observation_replans_from_the_scene_predicted_for_that_step():
    p, low, prefixes, chunks = rollout(1e-12, steps=7)
    # The first chunk at step 0, then every check re-plans: after 3 of its actions, and 3 into the new chunk.
    assert chunks == [STEPS, 3, 3] and p._replanner.replans == 2
    # A re-planned chunk starts from the scene its check corrected, so it reuses the check's prefix pass:
    # three chunks, three prefix passes (the first chunk's, and one per check).
    assert len(prefixes) == 3
    assert p.last_chunk_info["executed_steps"] == 3
    _, off, _, _ = rollout(0.0, steps=7)
    torch.testing.assert_close(low[:3], off[:3])
    assert not torch.allclose(low[3], off[3])


def test_cold_prior_never_checks_and_bad_thresholds_are_refused():
    p, _, prefixes, chunks = rollout(1e-12, prior_mode="cold")
    assert len(chunks) == 2 and len(prefixes) == 2 and p._replanner.checks == 0
    with pytest.raises(EvoSceneConfigError, match="replan_mismatch"):
        tiny_config(replan_mismatch=-1.0)


def test_a_replanned_chunk_is_the_chunk_a_fresh_call_would_plan():
    """Reusing the check's prefix changes the cost, not the chunk: the same actions as predict_action_chunk
    called afresh after the same 3 executed actions."""
    _, low, _, _ = rollout(1e-12, steps=4)
    torch.manual_seed(0)
    p = EvoScenePolicy(tiny_config(replan_mismatch=1e-12))
    p.eval()
    for t in range(3):  # no check is due before the 4th action
        p.select_action(make_batch(p.config, b=2, seed=t, with_actions=False), noise=fixed_noise(p, 2))
    fresh = p.predict_action_chunk(make_batch(p.config, b=2, seed=3, with_actions=False), noise=fixed_noise(p, 2),
                                   executed_steps=3)
    torch.testing.assert_close(low[3], fresh[:, 0])


def test_the_replanning_table_prints_holm_corrected_p(capsys):
    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    import replanning

    runs = {f"{c}/{m}": {"successes": s, "pc": 50.0, "wilson_95_pc": [10.0, 90.0], "replans": 0}
            for c in ("event", "static") for m, s in (("off", [False] * 10), ("on", [True] * 10))}
    replanning.print_table({"threshold": 0.5, "conditions": {"event": [], "static": []}, "results": runs,
                            "calibration": {c: {"median": 0.1, "q90": 0.2} for c in ("event", "static")},
                            "wall_min": 1.0})
    out = capsys.readouterr().out
    assert "on - off (won/lost, p, Holm)" in out and out.count("+100 pts (10/0, p<0.01, Holm<0.01)") == 2
