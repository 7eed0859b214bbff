"""The prior-content test (the paper's App. G, "own versus cross-episode donor prior"), as evaluation options.

`inference.prior_source="donor"`: each batch row starts its chunk from another row's carried prior, the next row's
(`lerobot-eval` steps its envs in lockstep, so that is another episode at the same step), instead of its own.
`inference.donor_view=<camera>`: that camera's frame is the next row's too (the paper's protocol of replacing one view by
another episode's frame). Paired with the own-prior run on the same evaluation seeds, the difference in success
says how much of what the policy does comes from the prior's own content. Both need a batch of at least 2.
"""

from __future__ import annotations

from torch import Tensor


class DonorBatchError(ValueError):
    """The donor test needs another episode in the batch to take from."""


def _next_row(x: Tensor) -> Tensor:
    if x.shape[0] < 2:
        raise DonorBatchError(
            "inference.prior_source=\"donor\" / inference.donor_view take the prior or frame of another episode in the batch, and this "
            "batch has one row; evaluate with --eval.batch_size >= 2 (lerobot-eval steps its envs in lockstep)."
        )
    return x.roll(1, dims=0)


def donor_prior(prior: Tensor) -> Tensor:
    """(B, N_prior, D): row i gets row i+1's prior (the last row the first's)."""
    return _next_row(prior)


def with_donor_view(images: list[Tensor], image_keys: list[str], view: str) -> list[Tensor]:
    """The per-view images with `view`'s frame taken from the next row."""
    return [_next_row(img) if key.endswith(f".{view}") or key == view else img for key, img in zip(image_keys, images)]
