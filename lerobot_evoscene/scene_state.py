"""The recurrent scene prior between chunk calls, for every way LeRobot drives a policy.

A chunk co-denoises its actions with the scene at the key frames k_1 < ... < k_K. Which of those scenes is the
next prior depends on how many of the chunk's actions ran before the next observation was taken, and that is
only known at the next call. So a chunk's scene tokens wait here, and the next call settles them with its
executed count:
- `select_action` (lerobot-eval, lerobot-rollout's sync engine): `n_action_steps`, the queue it drained;
- real-time chunking (lerobot-rollout's RTC engine): the index, in the previous chunk, of the first action of
  `prev_chunk_left_over`. LeRobot's ActionQueue hands back the very tensor this policy returned, so the index
  is found by exact match; `inference_delay` is not needed (those actions run after the observation);
- the async policy server: the difference between the observations' timesteps, passed as `executed_steps`;
- an explicit `executed_steps=` keyword overrides all of these.

The RTC engine calls from a background thread while the main thread may `reset()`: every access holds one
lock, and a chunk that was started before a reset is dropped rather than written into the new episode.

A count that is not one of the key frames gets the nearest one, with a warning, unless the chunk left a way to
denoise its scene at that count (`rescene`: sampled key frames, lerobot_evoscene/model/key_frame_offsets.py).
"""

from __future__ import annotations

import logging
import numbers
import threading
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ChunkTicket:
    """What a chunk call read at its start; handed back to `commit` so a reset in between is detected."""

    episode: int
    prior: Tensor | None  # None: the first chunk of the episode (the learned cold prior)
    executed_steps: int | None  # settled count of the previous chunk, None on the first chunk


class RecurrentSceneState:
    """Per-row scene prior of the running episode, plus the last chunk's scene awaiting its executed count."""

    def __init__(self, key_frame_offsets: list[int], chunk_size: int, default_executed: int):
        self.offsets = list(key_frame_offsets)
        self.chunk_size = chunk_size
        self.default_executed = default_executed
        self._lock = threading.Lock()
        self._episode = 0
        self._warned: set[str] = set()
        self._clear()

    def _clear(self) -> None:
        self._prior: Tensor | None = None
        self._pending_scene: Tensor | None = None  # (B, K, N_prior, D) of the last chunk
        self._last_actions: Tensor | None = None  # (B, chunk, A) the last chunk returned, for RTC matching
        self._rescene: Callable[[int], Tensor] | None = None  # executed count -> that chunk's scene after it
        self._rescened: dict[int, Tensor] = {}  # what _rescene gave, so a peek and the next call agree
        self._batch_size: int | None = None

    def reset(self) -> None:
        with self._lock:
            self._episode += 1
            self._clear()

    # --- the executed count ------------------------------------------------------------------------
    def key_frame_index(self, executed: int) -> int:
        """Key frame whose offset matches `executed`; the nearest one (warned once) otherwise."""
        if executed in self.offsets:
            return self.offsets.index(executed)
        idx = min(range(len(self.offsets)), key=lambda i: abs(self.offsets[i] - executed))
        self._warn_once(
            f"offset{executed}",
            "%d actions ran between two observations, but the scene is predicted only at key frames %s; the "
            "prior is key frame %d (train with matching key_frame_offsets to avoid a misaligned prior).",
            executed, self.offsets, self.offsets[idx],
        )
        return idx

    def _executed_from_left_over(self, left_over: Tensor) -> int:
        """Index in the last chunk of the left-over's first action (RTC); see the module docstring."""
        last = self._last_actions
        rows = left_over if left_over.dim() == 3 else left_over[None]
        if rows.shape[0] != last.shape[0] and rows.shape[0] == 1:
            rows = rows.expand(last.shape[0], -1, -1)
        a = rows.shape[-1]
        nonzero = rows[0].abs().sum(dim=-1) > 0
        if rows.shape[1] == 0 or not bool(nonzero.any()):
            return self.chunk_size  # the queue ran dry: the whole chunk was executed
        first = rows[0, 0].to(last.dtype)
        n = int(nonzero.nonzero().max()) + 1  # LeRobot zero-pads the left-over to its execution horizon
        for j in range(self.chunk_size):
            k = min(n, self.chunk_size - j)
            if torch.equal(last[0, j, :a], first) and torch.equal(last[0, j:j + k, :a], rows[0, :k].to(last.dtype)):
                return j
        self._warn_once(
            "nomatch",
            "prev_chunk_left_over is not a slice of the chunk this policy returned last (re-anchored relative "
            "actions?); assuming n_action_steps=%d actions ran. Pass executed_steps= to say how many did.",
            self.default_executed,
        )
        return self.default_executed

    def _settle(self, executed_steps: int | None, prev_chunk_left_over: Tensor | None) -> int:
        if executed_steps is None:
            if prev_chunk_left_over is not None and self._last_actions is not None:
                executed_steps = self._executed_from_left_over(prev_chunk_left_over)
            else:
                executed_steps = self.default_executed
        return self.check_executed(executed_steps)

    def check_executed(self, executed_steps) -> int:
        """A count of actions that ran, as an int in 1..chunk_size; checked on every call, the first included,
        so a wrong count fails where it is passed rather than one chunk later."""
        if torch.is_tensor(executed_steps) and executed_steps.numel() == 1 and not executed_steps.is_floating_point():
            executed_steps = executed_steps.item()
        if isinstance(executed_steps, bool) or not isinstance(executed_steps, numbers.Integral):
            raise TypeError(
                f"executed_steps={executed_steps!r} ({type(executed_steps).__name__}) must be an int: the number of "
                "the previous chunk's actions that ran before this observation."
            )
        executed_steps = int(executed_steps)
        if not 1 <= executed_steps <= self.chunk_size:
            raise ValueError(
                f"executed_steps={executed_steps}: the previous chunk holds {self.chunk_size} actions, so between 1 "
                f"and {self.chunk_size} of them can have run before this observation. Call policy.reset() at the "
                "start of an episode instead of passing 0, and re-plan before a chunk runs out."
            )
        return executed_steps

    # --- one chunk call ----------------------------------------------------------------------------
    def check_batch_size(self, batch_size: int) -> None:
        with self._lock:
            self._check_batch_size(batch_size)

    def _check_batch_size(self, batch_size: int) -> None:
        if self._batch_size is None:
            self._batch_size = batch_size
        elif batch_size != self._batch_size:
            raise RuntimeError(
                f"Batch size changed from {self._batch_size} to {batch_size} without policy.reset(): the "
                "recurrent scene prior and the action queue are held per batch row. Call policy.reset() at "
                "the start of each rollout (lerobot-eval does)."
            )

    @torch.compiler.disable  # plain Python state: lerobot-rollout may wrap predict_action_chunk in torch.compile
    def begin(self, batch_size: int, executed_steps: int | None = None,
              prev_chunk_left_over: Tensor | None = None) -> ChunkTicket:
        """Settle the previous chunk's write-back and return the prior this chunk starts from."""
        with self._lock:
            if executed_steps is not None:
                executed_steps = self.check_executed(executed_steps)
            self._check_batch_size(batch_size)
            executed = None
            if self._pending_scene is not None:
                executed = self._settle(executed_steps, prev_chunk_left_over)
                # ẑ^(k): the scene after the executed steps becomes this chunk's prior.
                self._prior = self._scene_after(executed).clone()
                self._pending_scene = self._rescene = None
                self._rescened = {}
            return ChunkTicket(self._episode, self._prior, executed)

    def _scene_after(self, executed: int) -> Tensor:
        if executed not in self.offsets and self._rescene is not None:
            if executed not in self._rescened:
                self._rescened[executed] = self._rescene(executed)
            return self._rescened[executed]
        return self._pending_scene[:, self.key_frame_index(executed)]

    @torch.compiler.disable
    def commit(self, ticket: ChunkTicket, scene: Tensor | None, actions: Tensor,
               rescene: Callable[[int], Tensor] | None = None) -> bool:
        """Keep this chunk's scene for the next call; False (and nothing kept) if a reset came in between.

        `rescene(executed)` -> (B, N_prior, D), when given, is this chunk's scene after a count that is not
        one of its key frames; it runs at most once per count (a peek and the next call share its result).
        """
        with self._lock:
            if ticket.episode != self._episode:
                return False
            self._pending_scene = None if scene is None else scene.detach().clone()
            self._rescene = rescene if scene is not None else None
            self._rescened = {}
            self._last_actions = actions.detach().clone()
            return True

    def peek_prior(self, executed_steps: int | None = None) -> Tensor | None:
        """The prior the next call would start from after `executed_steps` (default n_action_steps) actions."""
        with self._lock:
            if executed_steps is not None:
                executed_steps = self.check_executed(executed_steps)
            if self._pending_scene is None:
                return self._prior
            return self._scene_after(self._settle(executed_steps, None))

    def _warn_once(self, key: str, msg: str, *args) -> None:
        if key not in self._warned:
            self._warned.add(key)
            logger.warning(msg, *args)
