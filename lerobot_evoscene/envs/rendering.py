"""Render settings of the suite's cameras, importable without mujoco (the env plugin's config reads them)."""

from __future__ import annotations

# Multisample anti-aliasing of the offscreen render (MuJoCo's vis.quality.offsamples). 4 is MuJoCo's default and
# what every recording before the option had; 0 renders about 2x faster on a CPU (Mesa) renderer, with aliased
# edges. A policy is evaluated with the setting its demonstrations were recorded with.
MSAA_SAMPLES = 4


def check_msaa_samples(msaa_samples, field: str = "msaa_samples") -> None:
    if isinstance(msaa_samples, bool) or not isinstance(msaa_samples, int) or not 0 <= msaa_samples <= 16:
        raise ValueError(
            f"{field} is the number of anti-aliasing samples per pixel, an int in [0, 16] (4: the default; 0: "
            f"about 2x faster on a CPU renderer, aliased edges), got {msaa_samples!r}."
        )
