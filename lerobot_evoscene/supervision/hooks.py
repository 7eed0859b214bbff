"""Loss hooks: named training-only heads that read what the policy's forward already computed.

A hook is an `nn.Module` with a `weight`; `forward(ctx)` returns its unweighted loss term. A hook may also
`prepare(ctx)` before flow matching, e.g. to supply future scene targets (`ctx.scene_prediction`). The
policy builds the hooks named in `config.loss_hooks` under `policy.loss_hooks`, adds their weighted terms
and logs each one under the hook's name. Deployment builds none, so their weights never reach an export.

Register a new hook from anywhere, without editing the policy:

    @register_loss_hook("my_teacher")
    class MyTeacherHook(LossHook):
        def __init__(self, config, dims): super().__init__(weight=0.1); ...
        def forward(self, ctx): return ...
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

_REGISTRY: dict[str, Callable[..., "LossHook"]] = {}


@dataclass(frozen=True)
class ModelDims:
    hidden_size: int  # D, the VLM width
    num_views: int
    tokens_per_image: int
    state_dim: int
    action_dim: int


@dataclass
class LossContext:
    """Everything a hook may read. Tensors keep their graph: a hook's loss back-propagates into the policy."""

    config: Any
    batch: dict[str, Any]
    s_p: torch.Tensor  # (B, N_prior, D)
    s_obs: torch.Tensor  # (B, V, N_obs, D)
    image_hidden: torch.Tensor  # (B, V, T_img, D)
    state: torch.Tensor  # (B, S) normalized
    actions: torch.Tensor  # (B, chunk, A) normalized
    action_is_pad: torch.Tensor  # (B, chunk) bool
    hooks: dict[str, "LossHook"] = field(default_factory=dict)
    key_frame_offsets: torch.Tensor | None = None  # (B, K) with sampled key frames; None: config's fixed ones
    scene_prediction: torch.Tensor | None = None  # (B, K, N_prior, D), set by a hook in prepare()
    # Flow-matching intermediates, filled after the expert pass.
    tau: torch.Tensor | None = None
    scene_target: torch.Tensor | None = None
    scene_velocity: torch.Tensor | None = None
    action_velocity: torch.Tensor | None = None
    extras: dict[str, Any] = field(default_factory=dict)


class LossHook(nn.Module):
    def __init__(self, weight: float):
        super().__init__()
        self.weight = float(weight)

    def prepare(self, ctx: LossContext) -> None:  # noqa: B027 - optional phase
        """Runs before flow matching; default does nothing."""

    def forward(self, ctx: LossContext) -> torch.Tensor:
        raise NotImplementedError


def register_loss_hook(name: str):
    def deco(factory):
        if name in _REGISTRY and _REGISTRY[name] is not factory:
            raise ValueError(f"A loss hook named {name!r} is already registered ({_REGISTRY[name]}).")
        _REGISTRY[name] = factory
        return factory

    return deco


def registered_loss_hooks() -> list[str]:
    _import_builtin_hooks()
    return sorted(_REGISTRY)


def build_loss_hooks(names: list[str], config: Any, dims: ModelDims) -> nn.ModuleDict:
    _import_builtin_hooks()
    unknown = [n for n in names if n not in _REGISTRY]
    if unknown:
        raise ValueError(
            f"Unknown loss hook(s) {unknown} in `loss_hooks`; registered hooks: {sorted(_REGISTRY)}. "
            "Register your own with lerobot_evoscene.supervision.hooks.register_loss_hook."
        )
    return nn.ModuleDict({n: _REGISTRY[n](config, dims) for n in names})


def _import_builtin_hooks() -> None:
    import importlib

    for mod in ("geometric_anchor", "scene_predictor"):
        try:
            importlib.import_module(f"lerobot_evoscene.supervision.{mod}")
        except ModuleNotFoundError as e:
            if e.name != f"lerobot_evoscene.supervision.{mod}":
                raise
