"""Teacher targets of a training batch: hooks that match frozen-teacher features read them from here.

Targets are looked up by the batch's global frame index in the precomputed teacher cache (see
`lerobot_evoscene.teachers.cache`); the policy binds the cache of its dataset through `bind_dataset`.
"""

from __future__ import annotations

from typing import Any

import torch

from lerobot_evoscene.supervision.hooks import LossContext, LossHook
from lerobot_evoscene.teachers import TeacherCache, TeacherGrid, bind_teacher_cache, teacher_class


class TeacherTargetHook(LossHook):
    """A loss hook whose targets are teacher features; sizes its heads from the teacher's feature dims."""

    def __init__(self, weight: float, config: Any):
        super().__init__(weight)
        self._config = config
        self.image_keys = list(config.image_keys)
        self.grid = TeacherGrid.from_config(config)
        self.depth_dim, self.scene_dim = teacher_class(config.teacher).feature_dims(config.teacher_model_path)
        self._cache: TeacherCache | None = None

    def bind_dataset(self, dataset_meta: Any) -> None:
        """Load the dataset's teacher features; None (eval, deployment) leaves the hook unbound."""
        if dataset_meta is not None:
            self._cache = bind_teacher_cache(self._config, dataset_meta, self.image_keys)

    def bind_teacher_cache(self, cache: TeacherCache) -> None:
        self._cache = cache

    def teacher_targets(self, ctx: LossContext, kind: str, offsets: list[int] | None = None) -> torch.Tensor:
        if self._cache is None:
            raise RuntimeError(
                "No teacher features are bound to the loss hooks: build the policy with the training dataset's "
                "metadata (lerobot-train does: make_policy(cfg, ds_meta=...)) or call "
                "hook.bind_teacher_cache(TeacherCache.load(path)). For a policy that is not trained, set "
                "loss_hooks=[]."
            )
        index = ctx.batch.get("index")
        if not torch.is_tensor(index):
            raise RuntimeError(
                "The batch has no global frame `index`, which the teacher targets are looked up by; feed the "
                "policy LeRobotDataset batches through its preprocessor (both keep `index`)."
            )
        return self._cache.targets(index.reshape(-1), kind, self.image_keys, offsets, device=ctx.s_p.device)
