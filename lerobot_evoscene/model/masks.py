"""Attention masks as pure functions of a token layout.

Prefix order is [images (V views), language, obs slots (V groups), prior slots]. The asymmetric rules:
- image and language tokens see image and language tokens only: the pretrained pathway is untouched;
- an obs slot of view v sees view v's image tokens and the obs slots of its own group;
- a prior slot sees every obs slot and the prior slots, never image or language tokens;
- nothing in the prefix sees the prior slots except the prior slots.
The expert suffix [state | scene | actions] is block-causal and sees the whole (valid) prefix.
A lost view (an absent camera or an all-black frame) is masked: its image tokens and its obs slots are hidden
from every token, the expert included (`view_token_valid`); a token whose keys are all hidden sees itself only.
All masks are boolean, True = may attend; `to_additive` turns them into the float masks the VLM takes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

IMAGE, LANGUAGE, OBS_SLOT, PRIOR_SLOT = "image", "language", "obs_slot", "prior_slot"


@dataclass(frozen=True)
class Segment:
    kind: str
    length: int
    view: int = -1  # camera index for image and obs-slot segments


@dataclass(frozen=True)
class PrefixLayout:
    segments: tuple[Segment, ...]

    @classmethod
    def build(cls, image_tokens_per_view: list[int], n_language: int, n_obs_slots: int, n_prior_slots: int):
        segs = [Segment(IMAGE, n, v) for v, n in enumerate(image_tokens_per_view)]
        segs.append(Segment(LANGUAGE, n_language))
        segs += [Segment(OBS_SLOT, n_obs_slots, v) for v in range(len(image_tokens_per_view))]
        segs.append(Segment(PRIOR_SLOT, n_prior_slots))
        return cls(tuple(segs))

    @property
    def length(self) -> int:
        return sum(s.length for s in self.segments)

    @property
    def num_views(self) -> int:
        return sum(1 for s in self.segments if s.kind == IMAGE)

    def span(self, kind: str, view: int = -1) -> slice:
        """Token positions of one segment (the first matching kind/view)."""
        start = 0
        for s in self.segments:
            if s.kind == kind and (view < 0 or s.view == view):
                return slice(start, start + s.length)
            start += s.length
        raise KeyError(f"no {kind} segment for view {view} in layout")

    def token_kinds_and_views(self) -> tuple[list[str], list[int]]:
        kinds, views = [], []
        for s in self.segments:
            kinds += [s.kind] * s.length
            views += [s.view] * s.length
        return kinds, views


def prefix_allowed(layout: PrefixLayout) -> torch.Tensor:
    """(L, L) bool: entry [q, k] says whether prefix token q may attend to prefix token k."""
    kinds, views = layout.token_kinds_and_views()
    names = [IMAGE, LANGUAGE, OBS_SLOT, PRIOR_SLOT]
    kind = torch.tensor([names.index(k) for k in kinds])
    view = torch.tensor(views)
    q_kind, k_kind = kind[:, None], kind[None, :]
    q_view, k_view = view[:, None], view[None, :]
    content_k = (k_kind == 0) | (k_kind == 1)
    content_q = (q_kind == 0) | (q_kind == 1)
    same_view = q_view == k_view
    obs_q = q_kind == 2
    prior_q = q_kind == 3
    allowed = content_q & content_k
    allowed |= obs_q & same_view & ((k_kind == 0) | (k_kind == 2))
    allowed |= prior_q & ((k_kind == 2) | (k_kind == 3))
    return allowed


def view_token_valid(layout: PrefixLayout, present: torch.Tensor) -> torch.Tensor:
    """(B, L) bool: False at the image tokens and obs slots of each row's lost views (`present` (B, V) False)."""
    valid = torch.ones(present.shape[0], layout.length, dtype=torch.bool, device=present.device)
    for v in range(layout.num_views):
        for kind in (IMAGE, OBS_SLOT):
            span = layout.span(kind, v)
            valid[:, span] &= present[:, v : v + 1]
    return valid


def prefix_attention_mask(layout: PrefixLayout, token_valid: torch.Tensor) -> torch.Tensor:
    """(B, L, L) bool prefix mask; `token_valid` (B, L) marks real (non-padding) tokens.

    Padding keys are hidden from everyone; every token still sees itself so no softmax row is empty.
    """
    allowed = prefix_allowed(layout).to(token_valid.device)
    mask = allowed[None] & token_valid[:, None, :]
    eye = torch.eye(layout.length, dtype=torch.bool, device=token_valid.device)
    return mask | eye[None]


def suffix_allowed(n_state: int, n_scene: int, n_action: int) -> torch.Tensor:
    """(Ls, Ls) block-causal: state sees state; scene sees state+scene; actions see all three."""
    block = torch.tensor([0] * n_state + [1] * n_scene + [2] * n_action)
    return block[None, :] <= block[:, None]


def expert_attention_mask(prefix_valid: torch.Tensor, n_state: int, n_scene: int, n_action: int) -> torch.Tensor:
    """(B, Ls, Lp + Ls) bool: every suffix token sees the valid prefix plus its suffix blocks."""
    b = prefix_valid.shape[0]
    suffix = suffix_allowed(n_state, n_scene, n_action).to(prefix_valid.device)
    n_suffix = suffix.shape[0]
    pre = prefix_valid[:, None, :].expand(b, n_suffix, -1)
    return torch.cat([pre, suffix[None].expand(b, -1, -1)], dim=-1)


def to_additive(mask: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """(B, Lq, Lk) bool -> (B, 1, Lq, Lk) additive float mask (0 where allowed, dtype min elsewhere)."""
    out = torch.zeros(mask.shape, dtype=dtype, device=mask.device)
    out.masked_fill_(~mask, torch.finfo(dtype).min)
    return out[:, None]
