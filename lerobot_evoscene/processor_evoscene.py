"""Pre/post-processing pipelines for EvoScene, built on LeRobot's default steps plus tokenization."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.processor import ObservationProcessorStep, ProcessorStepRegistry
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from lerobot.processor.tokenizer_processor import TokenizerProcessorStep

from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
from lerobot_evoscene.model.inputs import EvoSceneInputError, parse_observation


@ProcessorStepRegistry.register(name="evoscene_input_check")
@dataclass
class EvoSceneInputCheckStep(ObservationProcessorStep):
    """Refuses observations the policy cannot read (no camera at all, extra cameras, wrong shapes or dtypes, NaN)
    before normalization would turn them into a broadcasting error deep inside torch."""

    image_keys: list[str] = field(default_factory=list)
    known_keys: list[str] = field(default_factory=list)
    state_dim: int = 0

    def observation(self, observation):
        parse_observation(observation, self.image_keys, self.state_dim, set(self.known_keys))
        # A camera sent as None is a lost view, like an absent key: dropped, so normalization does not read it.
        return {k: v for k, v in observation.items() if not (k in self.image_keys and v is None)}

    def get_config(self) -> dict[str, Any]:
        return {"image_keys": list(self.image_keys), "known_keys": list(self.known_keys), "state_dim": self.state_dim}

    def transform_features(self, features):
        return features
from lerobot_evoscene.model.tokenizer import load_tokenizer, resolve_tokenizer_name


@ProcessorStepRegistry.register(name="evoscene_tokenizer")
@dataclass
class EvoSceneTokenizerStep(TokenizerProcessorStep):
    """LeRobot's tokenizer step, able to build the built-in byte-level tokenizer offline."""

    def __post_init__(self):
        if self.tokenizer is None and self.tokenizer_name is not None:
            self.input_tokenizer = load_tokenizer(self.tokenizer_name)
        else:
            super().__post_init__()

    def get_task(self, transition):
        try:
            task = super().get_task(transition)
        except (KeyError, ValueError):
            task = None
        if task is None:
            raise EvoSceneInputError(
                "EvoScene needs a language instruction under the batch key 'task' (a string or a list of "
                "strings, one per row); none was found. Datasets provide it per frame; envs through "
                "`task_description`."
            )
        return task


def make_evoscene_pre_post_processors(
    config: EvoSceneConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[Any, Any]:
    s = make_default_policy_processor_steps(config, dataset_stats)
    tokenizer = EvoSceneTokenizerStep(
        tokenizer_name=resolve_tokenizer_name(config.tokenizer_name, config.pretrained_backbone_path),
        max_length=config.tokenizer_max_length,
        padding="max_length",
        padding_side="right",
    )
    check = EvoSceneInputCheckStep(
        image_keys=list(config.image_keys), known_keys=sorted(config.input_features),
        state_dim=config.robot_state_feature.shape[0] if config.robot_state_feature else 0,
    )
    return make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, check, s.normalize, tokenizer, s.to_device],
        output_steps=[s.unnormalize, s.to_cpu],
    )
