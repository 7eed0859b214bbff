"""Training noise keyed by sample: τ and the flow-matching noises of a sample depend only on (seed, training
call, the sample's global frame index).

So an uninterrupted run, a resumed run and a run split over several processes draw the same noise for the same
sample at the same step, and their losses agree; LeRobot's loop also draws from the global RNG (e.g. when it
rebuilds its data iterator), which would otherwise shift every later draw.
"""

from __future__ import annotations

import torch

_MASK = 2**63 - 1


class SampleNoise:
    def __init__(self, seed: int):
        self.seed = int(seed) & _MASK
        self.calls = 0

    def _row_seed(self, index: int) -> int:
        return (self.seed * 0x9E3779B97F4A7C15 + self.calls * 1_000_003 + index * 7919) & _MASK

    def draw(self, index: torch.Tensor, device, shapes: list[tuple[int, ...]]) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """index (B,) -> uniform (B,) and one standard-normal (B, *shape) tensor per shape."""
        self.calls += 1
        uniforms, normals = [], [[] for _ in shapes]
        for i in index.reshape(-1).tolist():
            g = torch.Generator(device=device)
            g.manual_seed(self._row_seed(int(i)))
            uniforms.append(torch.rand(1, generator=g, device=device))
            for out, shape in zip(normals, shapes):
                out.append(torch.randn(shape, generator=g, device=device))
        return torch.cat(uniforms), [torch.stack(n) for n in normals]

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"seed": torch.tensor(self.seed, dtype=torch.long), "calls": torch.tensor(self.calls, dtype=torch.long)}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.seed, self.calls = int(state["seed"]), int(state["calls"])
