"""How large a droplet a detector looks for, in pixels, from settings in µm and the rig's scale.

The size of an inkjet droplet is a fact of the printer (20–100 µm), not of the camera: settings
give it in µm, and the rig's ``RigContext.um_per_px`` (the config's ``scene.um_per_px``) turns it
into pixels, so one set of settings holds at 0.5 µm/px and at 5. A ``*_px`` setting, when given,
overrides its ``*_um`` twin for one detector.
"""

from __future__ import annotations

from pydantic import Field

from dropwatch.api import RigContext, Settings

DEFAULT_UM_PER_PX = 2.5  # the paper's rig, and the simulator's default camera


class PixelSizes(Settings):
    """The ``_px`` overrides every detector's ``min_/max_diameter_um`` settings have."""

    min_diameter_px: float | None = Field(
        None, gt=0, description="The smallest droplet in pixels, instead of min_diameter_um.")
    max_diameter_px: float | None = Field(
        None, gt=0, description="The largest droplet in pixels, instead of max_diameter_um.")


def um_per_px(context: RigContext | None) -> float:
    """The rig's scale, or :data:`DEFAULT_UM_PER_PX` when it is not known."""
    scale = getattr(context, "um_per_px", None)
    return float(scale) if scale else DEFAULT_UM_PER_PX


def diameter_range_px(settings, context: RigContext | None) -> tuple[float, float]:
    """``(smallest, largest)`` droplet diameter in pixels from ``settings``' ``min_/max_
    diameter_um`` (or their ``_px`` overrides); ValueError naming both when they cross."""
    scale = um_per_px(context)
    lo = settings.min_diameter_px if settings.min_diameter_px is not None else (
        settings.min_diameter_um / scale)
    hi = settings.max_diameter_px if settings.max_diameter_px is not None else (
        settings.max_diameter_um / scale)
    if not lo < hi:
        raise ValueError(f"the smallest droplet ({lo:.1f} px) must be smaller than the largest "
                         f"({hi:.1f} px): check min_diameter_um/max_diameter_um (or _px) and "
                         f"scene.um_per_px ({scale:g})")
    return float(lo), float(hi)
