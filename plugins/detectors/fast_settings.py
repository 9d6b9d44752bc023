"""The ``fast`` detector's YAML settings: its two modes' thresholds, the ground strips of a
window and the cold search's decimation (:mod:`.fast` says what each mode does with them)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from . import sizes


class FastDetectorSettings(sizes.PixelSizes):
    window_max_px: int = Field(
        128, ge=16,
        description="A view at most this many pixels wide and high is a tracking window (window "
                    "mode); a larger one is searched whole (cold mode), pixels.")
    weight_fraction: float = Field(
        0.1, gt=0, lt=0.5,
        description="Each pixel weighs its contrast minus this fraction of the peak contrast "
                    "(zero below) in the intensity-weighted centroid; the cut is kept at least "
                    "half the minimum contrast above the ground everywhere in the window.")
    min_contrast_grey8: float = Field(
        12.0, gt=0,
        description="A droplet's peak contrast must reach this many grey levels on the 8-bit "
                    "scale (×257 for 16-bit frames); less is 'none'. Keep it above the noise: "
                    "an empty window's extreme pixel is ~4 noise sigmas off the ground (a lone "
                    "noise pixel is then still 'none', being no droplet-sized blob).")
    min_diameter_um: float = Field(
        30.0, gt=0,
        description="Smallest diameter of a droplet, µm (at the rig's scene.um_per_px); a "
                    "smaller blob is a satellite.")
    max_diameter_um: float = Field(
        120.0, gt=0,
        description="Largest diameter of a droplet, µm (with its blur): sets the cold mode's "
                    "ground filter; a larger blob is not a droplet ('none').")
    several_weight_ratio: float = Field(
        0.5, gt=0, le=1,
        description="Status 'several' when a second blob's integrated contrast is more than "
                    "this fraction of the droplet's (a satellite's is ~1/16, and blur does not "
                    "change it as it does the blobs' areas).")
    min_satellite_area_px: int = Field(
        4, ge=1,
        description="Smallest blob counted as a satellite (its bounding box's area), pixels; "
                    "its peak contrast must also reach the minimum contrast.")
    shading_correction: bool = Field(
        True,
        description="Correct the centroid for the light's shading across the droplet, taken "
                    "from the ground's gradient relative to its level above black (exact for "
                    "vignetting and a backlight; for a front-lit droplet it assumes the ground "
                    "is lit like the droplet).")
    black_level_grey8: float = Field(
        2.0, ge=0,
        description="Grey level of no light (the camera's offset), 8-bit scale: the shading is "
                    "the ground's level above it.")
    min_ground_grey8: float = Field(
        2.0, gt=0,
        description="No shading correction when the ground is less than this far above "
                    "black_level_grey8, grey levels on the 8-bit scale (an unlit front-lit "
                    "ground says nothing about the light).")
    ground_strip_px: int = Field(
        16, ge=1,
        description="Width of the ground strips left and right of a window, pixels (inside a "
                    "window that is its own view: 2).")
    ground_gap_px: int = Field(
        16, ge=0,
        description="Distance of the ground strips from the window's left and right sides, "
                    "pixels: the ground is sampled this far outside the window, inside the "
                    "rig's view of the same name.")
    ground_extend_px: int = Field(
        24, ge=0,
        description="The ground strips reach this far above and below the window, pixels "
                    "(within the view): a longer lever for the vertical gradient.")
    ground_rows_px: int = Field(
        12, ge=0,
        description="Rows of each half-strip: the top and the bottom this many rows of the "
                    "strips' span (0: its upper and lower halves). On the simulated rig 12 rows "
                    "of 16 px give a mean centroid error of 0.0082 px front-lit and 0.0069 px "
                    "backlit, against 0.0093 and 0.0070 px for the halves of 8 px strips, from "
                    "a quarter of the rows read.")
    hard_views: Literal["paper", "report"] = Field(
        "paper",
        description="Cold mode: what decides a view whose droplet the quick search cannot take "
                    "as a clean disk (a ligament, a touching satellite, the nozzle it hangs "
                    "from, a lensing spot that fools the running-max ground, or no droplet "
                    "found at all): 'paper', the paper detector's cut of the view (slower); "
                    "'report', the quick search's own status.")
    decimation: Literal[1, 2, 4, 8] = Field(
        4, description="Cold mode: the view is searched at 1/decimation of its resolution.")
    cold_threshold_fraction: float = Field(
        0.2, gt=0, lt=1,
        description="Cold mode: blobs are where the decimated contrast exceeds this fraction of "
                    "its highest value in the view (and the minimum contrast).")
    cold_margin_px: int = Field(
        8, ge=2,
        description="Cold mode: the full-resolution window reaches this far beyond the "
                    "droplet's decimated blob on each side, pixels (its blurred skirt).")
