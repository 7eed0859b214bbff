"""Turn a LeRobot batch into the model's inputs, with errors that name the key and the fix.

Training batches carry a time axis (B, T, ...) when the config asks for past frames (warm priors); eval
batches from lerobot-eval have none (B, ...). Both are accepted here.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from lerobot.utils.constants import ACTION, OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS, OBS_STATE

logger = logging.getLogger(__name__)


class EvoSceneInputError(ValueError):
    """A batch does not match what the policy was configured for."""


@dataclass
class ModelInputs:
    images: list[torch.Tensor]  # per view (B, 3, H, W) float in [0, 1], current frame
    state: torch.Tensor  # (B, S)
    lang_tokens: torch.Tensor  # (B, L) long
    lang_mask: torch.Tensor  # (B, L) bool
    prev_images: list[torch.Tensor] | None = None  # frame t-P (warm-prior training)
    prev_state: torch.Tensor | None = None
    prev_is_pad: torch.Tensor | None = None  # (B,) frame t-P lies before the episode start
    actions: torch.Tensor | None = None  # (B, chunk, A)
    action_is_pad: torch.Tensor | None = None  # (B, chunk) bool

    @property
    def batch_size(self) -> int:
        return self.state.shape[0]


def _require(batch: dict, key: str, hint: str):
    if key not in batch or batch[key] is None:
        present = sorted(k for k in batch if isinstance(k, str))
        raise EvoSceneInputError(f"Batch lacks `{key}`. {hint} Keys present: {present}.")
    if not torch.is_tensor(batch[key]):
        raise EvoSceneInputError(
            f"`{key}` must be a torch.Tensor, got {type(batch[key]).__name__}. Run the batch through the "
            "policy's preprocessor, which converts and batches observations."
        )
    return batch[key]


def _split_time(x: torch.Tensor, base_ndim: int, key: str) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Returns (current, first) along the optional time axis: (B, *base) or (B, T, *base)."""
    if x.ndim == base_ndim + 1:
        return x, None
    if x.ndim == base_ndim + 2:
        return x[:, -1], (x[:, 0] if x.shape[1] > 1 else None)
    raise EvoSceneInputError(
        f"`{key}` has shape {tuple(x.shape)}; expected (B, {'...' if base_ndim else ''}) with "
        f"{base_ndim + 1} dims, or (B, T, ...) with {base_ndim + 2}."
    )


_WARNED_ABSENT: set[str] = set()


def _warn_absent(keys: list[str]) -> None:
    new = [k for k in keys if k not in _WARNED_ABSENT]
    if new:
        _WARNED_ABSENT.update(new)
        logger.warning("Camera(s) %s absent from the batch: read as lost views (masked out of the prefix). If they "
                       "should be there, check the env/dataset camera names or pass --rename_map.", new)


# How far a float image may stray outside [0, 1] (interpolation and colour jitter overshoot slightly).
IMAGE_RANGE_TOLERANCE = 0.01


def _check_unit_range(img: torch.Tensor, key: str) -> None:
    lo, hi = torch.aminmax(img.detach())
    lo, hi = float(lo), float(hi)
    if lo < -IMAGE_RANGE_TOLERANCE or hi > 1.0 + IMAGE_RANGE_TOLERANCE:
        scale = " (a 0..255 image? divide it by 255)" if hi > 2.0 else ""
        raise EvoSceneInputError(
            f"`{key}` must be a float image in [0, 1]; its values range over [{lo:g}, {hi:g}]{scale}. Run the "
            "batch through the policy's preprocessor, which converts uint8 frames to float."
        )


def _check_finite(x: torch.Tensor, key: str, batch: dict) -> None:
    if torch.isfinite(x).all():
        return
    bad = (~torch.isfinite(x)).reshape(x.shape[0], -1).any(dim=1).nonzero().flatten().tolist()
    where = []
    for row in bad[:5]:
        ep = batch.get("episode_index")
        idx = batch.get("index")
        ep_s = f"episode {int(ep[row])}" if torch.is_tensor(ep) else "episode ?"
        idx_s = f"frame index {int(idx[row])}" if torch.is_tensor(idx) else "frame index ?"
        where.append(f"row {row} ({ep_s}, {idx_s})")
    raise EvoSceneInputError(
        f"`{key}` contains NaN or inf in {', '.join(where)}; the batch was refused. Clean or drop those "
        "frames in the dataset (e.g. re-record the episode, or filter with --dataset.episodes)."
    )


def _is_camera_key(key) -> bool:
    return isinstance(key, str) and key.startswith("observation.image") and not key.endswith("_is_pad")


def parse_observation(batch: dict, image_keys: list[str], state_dim: int, known_keys: set[str] | None = None):
    """Cameras and state of a batch -> (images, first-frame images, state, first-frame state); raises
    EvoSceneInputError naming the key and the fix. `known_keys`: the config's input features; a camera key
    outside them is refused."""
    if known_keys is not None:
        extra = sorted(k for k in batch if _is_camera_key(k) and k not in known_keys)
        if extra:
            raise EvoSceneInputError(
                f"Batch has camera key(s) {extra} the policy was not configured with (known cameras: "
                f"{sorted(k for k in known_keys if _is_camera_key(k))}). Rename them with --rename_map, or drop them."
            )
    images, prev_images, absent = [], [], []
    for key in image_keys:
        if batch.get(key) is None:  # a lost camera, as LeRobot's pi05 reads an absent image key: masked
            absent.append(key)
            images.append(None)
            prev_images.append(None)
            continue
        img = _require(batch, key, "")
        if not torch.is_tensor(img) or not img.is_floating_point():
            raise EvoSceneInputError(
                f"`{key}` must be a float tensor in [0, 1] shaped (B, 3, H, W); got "
                f"{type(img).__name__} {getattr(img, 'dtype', '')}. Run the batch through the policy's "
                "preprocessor (lerobot-train/eval convert uint8 frames to float)."
            )
        cur, first = _split_time(img, 3, key)
        if cur.shape[-3] != 3 or min(cur.shape[-2:]) < 2:
            raise EvoSceneInputError(f"`{key}` must be channel-first RGB (B, 3, H, W); got shape {tuple(img.shape)}.")
        _check_finite(cur, key, batch)
        _check_unit_range(img, key)
        images.append(cur)
        prev_images.append(first)
    if len(absent) == len(image_keys):
        _require(batch, image_keys[0], "No camera the policy was trained with is in the batch: check the env/dataset "
                                       "camera names or pass --rename_map.")
    if absent:
        _warn_absent(absent)
        like = next(i for i in images if i is not None)
        like_prev = next((p for i, p in zip(images, prev_images) if i is not None), None)
        prev_images = [torch.zeros_like(like_prev) if p is None and i is None and like_prev is not None else p
                       for i, p in zip(images, prev_images)]
        images = [torch.zeros_like(like) if i is None else i for i in images]  # black: read as a lost view
    b = images[0].shape[0]
    for key, img in zip(image_keys, images):
        if img.shape[0] != b:
            raise EvoSceneInputError(f"`{key}` has batch size {img.shape[0]}, other cameras {b}.")

    state = _require(batch, OBS_STATE, "EvoScene reads the robot state r_t from `observation.state`.")
    state, prev_state = _split_time(state, 1, OBS_STATE)
    if state.shape[-1] != state_dim or state.shape[0] != b:
        raise EvoSceneInputError(
            f"`{OBS_STATE}` has shape {tuple(state.shape)}; expected ({b}, {state_dim}) as in the config's input "
            "features."
        )
    _check_finite(state, OBS_STATE, batch)
    return images, prev_images, state, prev_state


def parse_batch(batch: dict, image_keys: list[str], state_dim: int, action_dim: int,
                training: bool, known_keys: set[str] | None = None) -> ModelInputs:
    images, prev_images, state, prev_state = parse_observation(batch, image_keys, state_dim, known_keys)
    b = state.shape[0]
    tokens = _require(batch, OBS_LANGUAGE_TOKENS, "Run the batch through the EvoScene preprocessor, which "
                                                  "tokenizes the `task` string.")
    mask = _require(batch, OBS_LANGUAGE_ATTENTION_MASK, "Run the batch through the EvoScene preprocessor.")

    if (not torch.is_tensor(tokens) or not torch.is_tensor(mask) or tokens.ndim != 2 or tokens.shape != mask.shape
            or tokens.shape[0] != b or tokens.is_floating_point()):
        raise EvoSceneInputError(
            f"`{OBS_LANGUAGE_TOKENS}` and `{OBS_LANGUAGE_ATTENTION_MASK}` must be integer/bool tensors of one shape "
            f"(B={b}, L); got {getattr(tokens, 'shape', type(tokens))} and {getattr(mask, 'shape', type(mask))}."
        )
    out = ModelInputs(images=images, state=state, lang_tokens=tokens.long(), lang_mask=mask.bool())
    if prev_state is not None and all(p is not None for p in prev_images):
        out.prev_images, out.prev_state = prev_images, prev_state
        pad = batch.get(f"{OBS_STATE}_is_pad")
        out.prev_is_pad = pad[:, 0].bool() if torch.is_tensor(pad) and pad.ndim == 2 else torch.zeros(
            b, dtype=torch.bool, device=state.device)

    if training:
        actions = _require(batch, ACTION, "Training needs the action chunk under `action`.")
        if actions.ndim != 3 or actions.shape[0] != b or actions.shape[-1] != action_dim:
            raise EvoSceneInputError(
                f"`{ACTION}` has shape {tuple(actions.shape)}; expected ({b}, chunk_size, {action_dim}). The "
                "dataset must be read with the policy's action delta timestamps."
            )
        _check_finite(actions, ACTION, batch)
        out.actions = actions
        pad = batch.get(f"{ACTION}_is_pad")
        out.action_is_pad = (pad.bool() if torch.is_tensor(pad)
                             else torch.zeros(actions.shape[:2], dtype=torch.bool, device=actions.device))
    return out
