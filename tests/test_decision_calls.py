"""A memory task's decision call, found in a recorded dataset by its episodes' facts: the call that observes the
decision step's frame (or a frame up to P - 1 later) and no other."""

import pytest
import torch
from helpers import tiny_config

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.data.decision_calls import DecisionCalls
from lerobot_evoscene.data.episode_events import read_episode_record
from lerobot_evoscene.data.record_suite import record_suite_report
from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

P = 4


@pytest.fixture(scope="module")
def remember_side_meta(tmp_path_factory):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root = tmp_path_factory.mktemp("dc") / "rs"
    record_suite_report(root, "local/dc", "remember_side", episodes=3, seed=1, randomized=True, resolution=32,
                        teacher=False)
    return LeRobotDatasetMetadata("local/dc", root=root)


def test_each_episodes_decision_call_is_the_first_at_or_after_its_decision_step(remember_side_meta):
    meta = remember_side_meta
    calls = DecisionCalls.from_dataset_meta(meta)
    assert len(calls) == meta.total_episodes == 3
    for episode, start, end in zip(meta.episodes["episode_index"], meta.episodes["dataset_from_index"],
                                   meta.episodes["dataset_to_index"], strict=True):
        d = start + read_episode_record(meta.root, episode)["facts"]["decision_step"]
        assert start < d < end
        frames = torch.arange(start, end)
        at = calls.at(torch.full_like(frames, episode), frames, P)
        assert frames[at].tolist() == list(range(d, d + P))
        # Another episode's decision frames are not this one's.
        other = (episode + 1) % 3
        assert not calls.at(torch.tensor([other]), torch.tensor([d]), P).any()


def test_the_policy_binds_the_decision_calls_only_when_it_weights_them(remember_side_meta):
    weighted = EvoScenePolicy(tiny_config(train_prior_mode="bptt", bptt_decision_weight=4.0),
                              dataset_meta=remember_side_meta)
    assert len(weighted._decision_calls) == 3
    plain = EvoScenePolicy(tiny_config(train_prior_mode="bptt"), dataset_meta=remember_side_meta)
    assert plain._decision_calls is None


def test_a_dataset_without_decision_steps_is_refused_by_name(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    root = tmp_path / "reach"
    record_suite_report(root, "local/reach", "reach", episodes=1, seed=0, resolution=32, teacher=False)
    with pytest.raises(EvoSceneConfigError, match=r"decision_step.*bptt_decision_weight=1\.0"):
        EvoScenePolicy(tiny_config(train_prior_mode="bptt", bptt_decision_weight=4.0),
                       dataset_meta=LeRobotDatasetMetadata("local/reach", root=root))
