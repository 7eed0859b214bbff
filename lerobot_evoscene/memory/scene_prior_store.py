"""The stored training prior (`train_prior_mode="stored"`): Alg. 1's carried prior s̄_t, kept between passes.

Recurrent replay's stored-state technique: when a sample of frame t is trained, the scene it hands to the next
control call (its co-denoising target at the key frame of P = n_action_steps executed actions, the scene the
deployed path writes back when its denoiser is exact) is kept under t's global frame index. A later sample of
frame t + P of the same episode starts from that stored prior instead of the learned first-chunk one. The
prior is stale by one pass over the data, and no gradient flows through it; the chain of carried scenes grows
by one link per pass, through the residual path from the prior slots to s_p.

Sizing: a prior is N_prior x D values, kept in bfloat16: 16 x 2048 x 2 bytes = 64 KiB per frame at the paper's
sizes, so a million frames need 64 GB (8 x 128 x 2 = 2 KiB per frame for the tiny preset). The store lives in
memory and is written into training checkpoints (`STORE_FILE`), so `--resume=true` continues with it. With
several processes every write is gathered, so each process holds the same store whatever its data shard.
"""

from __future__ import annotations

import torch
from torch import Tensor

STORE_FILE = "scene_prior_store.safetensors"
STORE_DTYPE = torch.bfloat16


class ScenePriorStore:
    def __init__(self):
        self._prior: dict[int, Tensor] = {}  # global frame index -> (N_prior, D)
        self._episode: dict[int, int] = {}

    def __len__(self) -> int:
        return len(self._prior)

    def lookup(self, index: Tensor, episode: Tensor, period: int, cold: Tensor) -> tuple[Tensor, Tensor]:
        """Prior of each row: the one stored for frame index - period of the same episode, else `cold`.

        Returns the (B, N_prior, D) priors and the (B,) bool mask of rows that found a stored one.
        """
        rows, hits = [], []
        for i, (t, ep) in enumerate(zip(index.reshape(-1).tolist(), episode.reshape(-1).tolist())):
            src = int(t) - period
            hit = self._episode.get(src) == int(ep)
            rows.append(self._prior[src].to(cold.device, cold.dtype) if hit else cold[i])
            hits.append(hit)
        return torch.stack(rows), torch.tensor(hits, device=cold.device)

    def write(self, index: Tensor, episode: Tensor, prior: Tensor) -> None:
        """Keep each row's handed-on prior (detached) under its frame index; gathered over processes."""
        index, episode, prior = _gather(index.reshape(-1).long(), episode.reshape(-1).long(),
                                        prior.detach().to(STORE_DTYPE))
        for t, ep, p in zip(index.tolist(), episode.tolist(), prior.cpu()):
            self._prior[int(t)] = p.clone()
            self._episode[int(t)] = int(ep)

    def state_dict(self) -> dict[str, Tensor]:
        keys = sorted(self._prior)
        if not keys:
            return {"index": torch.zeros(0, dtype=torch.long), "episode": torch.zeros(0, dtype=torch.long)}
        return {"index": torch.tensor(keys, dtype=torch.long),
                "episode": torch.tensor([self._episode[k] for k in keys], dtype=torch.long),
                "prior": torch.stack([self._prior[k] for k in keys])}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self._prior, self._episode = {}, {}
        if "prior" in state:
            for t, ep, p in zip(state["index"].tolist(), state["episode"].tolist(), state["prior"]):
                self._prior[int(t)] = p.to(STORE_DTYPE).clone()
                self._episode[int(t)] = int(ep)


def _gather(index: Tensor, episode: Tensor, prior: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Every process's rows (per-process batches may differ in size: padded to the largest, then cut)."""
    import torch.distributed as dist

    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return index, episode, prior
    world = dist.get_world_size()
    # gloo cannot all-gather bfloat16 everywhere, so the values travel as float32.
    device = prior.device
    n = torch.tensor([index.numel()], device=device)
    sizes = [torch.zeros_like(n) for _ in range(world)]
    dist.all_gather(sizes, n)
    most = int(max(s.item() for s in sizes))

    def padded(x: Tensor) -> Tensor:
        out = x.new_zeros((most, *x.shape[1:]))
        out[: x.shape[0]] = x
        return out

    parts = []
    for x in (index.to(device), episode.to(device), prior.float()):
        bufs = [torch.zeros_like(padded(x)) for _ in range(world)]
        dist.all_gather(bufs, padded(x))
        parts.append(torch.cat([b[: int(s.item())] for b, s in zip(bufs, sizes)]))
    return parts[0], parts[1], parts[2].to(STORE_DTYPE)
