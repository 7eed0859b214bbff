"""A checkpoint loads only as what it was trained as.

What its weights were trained with is kept in model.safetensors' metadata and checked on load.

Some config fields change what the policy does without changing any tensor's shape: the chunk's length, the
key frames, the scene slots, the image size, the cameras and their order, the expert's time conditioning. A
config.json edited after training (or a command-line override at evaluation) would load such a checkpoint
silently and act on the wrong plan. Their trained values travel inside the weights file, so the check does not
depend on the config.json beside it; a load whose config disagrees is refused, naming both values. A
checkpoint saved before this check has no such metadata: it loads, with one line saying it could not be checked.
"""

from __future__ import annotations

import json
import logging

logger = logging.getLogger(__name__)

METADATA_KEY = "evoscene.trained_with"

# Dotted config paths, as on the command line. Sizes that shape a tensor are caught by the weights already;
# these are the fields that would not be. key_frame_offsets is checked only where training fixed them. The
# memory routes are not here: a checkpoint may load into a config that adds one, which starts at its fixed
# initialisation (modeling_evoscene.FIXED_INIT_MODULES), to continue training with it.
TRAINED_WITH_FIELDS = (
    "chunk_size", "num_key_frames", "key_frame_offsets", "key_frame_sampling", "n_obs_slots", "n_prior_slots",
    "image_size", "image_keys", "tokenizer_max_length", "scene_prefix", "scene_tokens", "rope_theta",
    "min_period", "max_period", "expert_time_conditioning", "action_time_mlp",
    "scratch.keypoints_per_view", "scratch.keypoint_route", "scratch.keypoint_presence",
)


def _value(config, path: str):
    value = config
    for part in path.split("."):
        value = getattr(value, part)
    return list(value) if isinstance(value, (list, tuple)) else value


def trained_with(config) -> dict[str, str]:
    """The safetensors metadata to save beside the weights (string values, as the format requires)."""
    return {METADATA_KEY: json.dumps({name: _value(config, name) for name in TRAINED_WITH_FIELDS})}


class EvoSceneCheckpointError(RuntimeError):
    """A checkpoint does not fit the policy built from its config."""


def check_trained_with(config, metadata: dict[str, str] | None, model_file: str) -> None:
    """Refuse `config` where it differs from the trained values stored in `metadata`."""
    stored = (metadata or {}).get(METADATA_KEY)
    if stored is None:
        logger.info("%s was saved before checkpoints recorded what they were trained with: its config.json "
                    "could not be checked against its weights.", model_file)
        return
    trained = json.loads(stored)
    differ = []
    for name, value in trained.items():
        if name == "key_frame_offsets" and trained.get("key_frame_sampling") == "sampled":
            continue  # sampled offsets: any offsets are valid at inference
        now = _value(config, name)
        if json.loads(json.dumps(now)) != value:
            differ.append(f"`{name}` is {now!r} but the weights were trained with {value!r}")
    if differ:
        raise EvoSceneCheckpointError(
            f"{model_file} does not match the config it is loaded with: " + "; ".join(differ) + ". These fields "
            "change what the policy does without changing a weight's shape, so it would run on the wrong plan. "
            "Restore them in config.json (or drop the command-line override), or retrain with the new values."
        )
