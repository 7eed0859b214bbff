"""Pre/post-processing pipelines for EvoScene, built on LeRobot's default steps plus tokenization."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.processor import ProcessorStepRegistry
from lerobot.processor.factory import make_default_policy_processor_steps, make_policy_processor_pipelines
from lerobot.processor.tokenizer_processor import TokenizerProcessorStep

from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
from lerobot_evoscene.model.inputs import EvoSceneInputError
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
    return make_policy_processor_pipelines(
        input_steps=[s.rename_observations, s.add_batch_dim, s.normalize, tokenizer, s.to_device],
        output_steps=[s.unnormalize, s.to_cpu],
    )
