"""Cue recall (beyond the paper, privileged): the carried scene restores the keypoint features of a cue it no
longer sees.

The scene-to-keypoints route (memory/scene_to_state.py) adds a map of s_p to the keypoint features inside the
expert's state token, where a checkpoint trained with the cue in view reads it. The paper's losses never say
what that map should write: the action loss of a decision call reaches it only as a weak, late signal, and 400
unrolled steps moved it by 0.002 per weight (benchmarks/results/memory/README.md, variant 22). Cue recall gives
it a dense target from the simulator: a counterfactual recording of the same episodes with the cue kept in view
(same seeds, same expert, the cue never hidden) gives, at every frame, the keypoint features the policy would see
were the cue still there. The loss is

    L_recall = mean over the V·K·F features of (sg(kp_t) + P · flatten(s_p) - kp_t^lit)²,

with sg(kp_t) the call's own keypoints (no gradient: the stem keeps seeing what is there) and kp_t^lit the
lit recording's, read from a file (memory/cue_recall_targets.py). Where the cue is in view both agree and the
route is trained to add nothing; after it goes out the route must write the cue back, which only a carried
prior that kept it can do. Like the privileged sim teacher, the target needs the simulator: deployment never
reads it.
"""

from __future__ import annotations

import json
from pathlib import Path

from safetensors import safe_open
from torch import Tensor

from lerobot_evoscene.configuration_evoscene import EvoSceneConfigError
from lerobot_evoscene.teachers.cache import row_of_index, rows_at, save_tensors

DEFAULT_FILE = Path("teachers") / "cue_recall.safetensors"  # under the dataset root it is a target for


def default_targets_path(root: str | Path) -> Path:
    return Path(root) / DEFAULT_FILE


class CueRecallTargets:
    """Lit keypoint features of every frame of a dataset, looked up by global frame index."""

    def __init__(self, index: Tensor, keypoints: Tensor, metadata: dict[str, str]):
        self.index = index.long()
        self.keypoints = keypoints.float()  # (N, V, K, F)
        self.metadata = dict(metadata)
        self._row_of = row_of_index(self.index)

    def save(self, path: str | Path) -> Path:
        return save_tensors({"index": self.index, "keypoints": self.keypoints}, path, self.metadata)

    @classmethod
    def load(cls, path: str | Path) -> CueRecallTargets:
        with safe_open(str(path), framework="pt") as f:
            return cls(f.get_tensor("index"), f.get_tensor("keypoints"), f.metadata() or {})

    @property
    def camera_keys(self) -> list[str]:
        return json.loads(self.metadata.get("camera_keys", "[]"))

    def check(self, image_keys: list[str], feature_shape: tuple[int, ...], path: Path) -> None:
        """Raise naming what differs between this file and the policy it is to train."""
        if self.camera_keys != list(image_keys) or tuple(self.keypoints.shape[1:]) != tuple(feature_shape):
            raise EvoSceneConfigError(
                f"The cue recall targets at {path} hold cameras {self.camera_keys} with keypoints "
                f"{tuple(self.keypoints.shape[1:])}; the policy reads {list(image_keys)} with {tuple(feature_shape)} "
                "(views, keypoints per view, features). Write them again with a checkpoint of this policy's shape: "
                "python -m lerobot_evoscene.memory.cue_recall_targets."
            )

    def lookup(self, index: Tensor) -> Tensor:
        """(B,) global frame indices -> (B, V·K·F) lit keypoint features."""
        rows = rows_at(self._row_of, index)
        if bool((rows < 0).any()):
            missing = index.reshape(-1).long().cpu()[rows < 0][:5].tolist()
            raise EvoSceneConfigError(
                f"Frames {missing} have no cue recall target ({len(self.index)} frames in the file); the file "
                "was written for another dataset. Write it for this one: python -m "
                "lerobot_evoscene.memory.cue_recall_targets."
            )
        return self.keypoints[rows].flatten(1).to(index.device)


def load_for_training(config, dataset_meta, image_keys: list[str], keypoints) -> CueRecallTargets | None:
    """The targets `memory.cue_recall_weight` > 0 trains against, checked against the policy's cameras and keypoints
    (model/visual_keypoints.py): `memory.cue_recall_targets`, or the default file under the training dataset's root.
    None without a weight or without a dataset (lerobot-eval reloads the policy with none)."""
    if config.memory.cue_recall_weight == 0.0 or dataset_meta is None:
        return None
    path = Path(config.memory.cue_recall_targets) if config.memory.cue_recall_targets else default_targets_path(dataset_meta.root)
    if not path.is_file():
        raise EvoSceneConfigError(
            f"`memory.cue_recall_weight`={config.memory.cue_recall_weight} trains against lit keypoint features, but {path} does "
            "not exist. Record the same episodes with the cue kept in view (record_suite --events with the task's "
            "cue_visible_events: show:cue@cue, or hide:occluder@cue on occluded_reach) "
            "and write them with python -m lerobot_evoscene.memory.cue_recall_targets --checkpoint CKPT --lit-root "
            "LIT --root DATA, or set memory.cue_recall_weight=0."
        )
    targets = CueRecallTargets.load(path)
    targets.check(image_keys, (len(image_keys), keypoints.num_keypoints, keypoints.stem.features), path)
    return targets


def cue_recall_loss(model, prefix, target: Tensor) -> Tensor:
    """(B,) mean squared gap between the keypoint features the expert reads (the call's own, without gradient,
    plus the scene-to-keypoints route of s_p) and the lit recording's."""
    kp = prefix.keypoints.float().flatten(1).detach()
    restored = kp + model.scene_to_keypoints(prefix.s_p)
    return ((restored - target.to(restored)) ** 2).mean(dim=1)
