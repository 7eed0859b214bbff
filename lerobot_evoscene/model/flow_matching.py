"""Joint action-scene flow matching: one shared τ, independent noises, x^τ = τ·ε + (1-τ)·x_0, target ε - x_0."""

from __future__ import annotations

from collections.abc import Callable

import torch


def time_from_uniform(u: torch.Tensor, mode: str) -> torch.Tensor:
    """Flow time τ from uniform draws u in [0, 1)."""
    if mode == "uniform":
        return u
    # pi0.5 recipe: Beta(1.5, 1) biased towards noisy times, kept off the endpoints. Beta(a, 1) = U^(1/a).
    return u.pow(1 / 1.5) * 0.999 + 0.001


def interpolate(x0: torch.Tensor, noise: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    t = tau.view(-1, *([1] * (x0.dim() - 1)))
    return t * noise + (1 - t) * x0


def velocity_target(x0: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    return noise - x0


VelocityFn = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
# (actions x_τ, τ as a float, x -> v_actions at the current scene tokens) -> guided v_actions; LeRobot's
# RTCProcessor.denoise_step has this shape.
ActionGuidance = Callable[[torch.Tensor, float, Callable[[torch.Tensor], torch.Tensor]], torch.Tensor]


def euler_integrate(velocity: VelocityFn, actions: torch.Tensor, scene: torch.Tensor, num_steps: int,
                    action_guidance: ActionGuidance | None = None):
    """Integrate from τ=1 (noise) to τ=0; `velocity(actions, scene, tau) -> (v_actions, v_scene)`.

    `action_guidance` steers only the action velocity (real-time chunking's inpainting of the previous chunk's
    left-over). The scene tokens keep their own velocity from the same expert pass; they do not attend to the
    action tokens (block-causal expert mask), so guidance leaves them, and the next prior, unchanged.
    """
    dt = -1.0 / num_steps
    b = actions.shape[0]
    for i in range(num_steps):
        t = 1.0 + i * dt
        tau = torch.full((b,), t, device=actions.device, dtype=torch.float32)
        if action_guidance is None:
            v_a, v_s = velocity(actions, scene, tau)
        else:
            out = {}

            def v_actions(x, scene=scene, tau=tau, out=out):
                v, out["scene"] = velocity(x, scene, tau)
                return v

            v_a = action_guidance(actions, t, v_actions)
            v_s = out["scene"].detach()
        actions = actions + dt * v_a
        scene = scene + dt * v_s
    return actions, scene
