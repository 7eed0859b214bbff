"""A memory task's decision call, located in a recorded dataset by its episodes' event records.

A memory task is decided at one control call: the first that observes the scene at or after the decision step
(the recorded facts' ``decision_step``: the candidates appear, the cue is long gone). In an unroll over the task's
span, the delay calls' losses (hold still, a future scene with the cue out) outnumber that call's, so the gradient
that would reward keeping the cue is a small share of the loss. ``bptt_decision_weight`` scales the decision
call's loss; the call is found by its frame's global dataset ``index``, which LeRobot's processors keep in every
batch (they drop ``frame_index``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.data.episode_events import read_episode_record

DECISION_FACT = "decision_step"


class DecisionCalls:
    """Global frame index of each episode's decision step; an episode without one has no decision call."""

    def __init__(self, decision_index: dict[int, int]):
        self._decision_index = decision_index

    @classmethod
    def from_dataset_meta(cls, dataset_meta) -> DecisionCalls:
        episodes = dataset_meta.episodes
        root = Path(dataset_meta.root)
        found = {}
        for episode, start in zip(episodes["episode_index"], episodes["dataset_from_index"], strict=True):
            facts = read_episode_record(root, int(episode))["facts"]
            if DECISION_FACT in facts:
                found[int(episode)] = int(start) + int(facts[DECISION_FACT])
        if not found:
            raise EvoSceneConfigError(
                f"`bptt_decision_weight` weights each episode's decision call, but no episode of the dataset at "
                f"{root} records a `{DECISION_FACT}` (meta/evoscene_events/). Record a memory task with "
                "lerobot_evoscene.data.record_suite (remember_side, remember_color, occluded_reach), or set "
                "bptt_decision_weight=1.0."
            )
        return cls(found)

    def __len__(self) -> int:
        return len(self._decision_index)

    def at(self, episode: Tensor, index: Tensor, period: int) -> Tensor:
        """(B,) bool: the call observing global frame `index` is its episode's first at or after the decision
        (decision <= index < decision + period, P = period frames between calls)."""
        decision = torch.tensor([self._decision_index.get(int(e), -1) for e in episode.reshape(-1).tolist()],
                                device=index.device)
        index = index.reshape(-1)
        return (decision >= 0) & (index >= decision) & (index < decision + period)
