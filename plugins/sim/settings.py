"""The YAML sections of the sim stage, strobe and camera. Every default gives a working rig, so
``camera: {type: sim}`` alone is a valid section."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from dropwatch.api import Settings, parse_nozzle_id

from .optics import corner_radius_px

Vec3 = tuple[float, float, float]
HEAD_SETTINGS = ("nozzle_speed_spread_m_s", "nozzle_angle_spread_deg", "nozzle_volume_spread",
                 "dead_nozzles", "weak_nozzles", "misdirected_nozzles", "crosstalk_speed_m_s")


class SimStageSettings(Settings):
    """Mechanics of the simulated XYZ stage (stepper motors, no encoders)."""

    backlash_um: Vec3 = Field(
        (2.0, 2.0, 2.0), description="Backlash per axis (X, Y, Z) in µm: the dead band the "
        "carriage lags by after a reversal.")
    position_error_um: float = Field(
        0.1, ge=0.0, description="σ of the random positioning error per axis and move, µm.")
    settle_time_s: float = Field(
        0.0, ge=0.0, description="Simulated time from move_to until the stage is still, s "
        "(0: wait_settled returns at once).")
    travel_um: float = Field(
        25000.0, gt=0.0, description="Travel limit: moves beyond ±travel_um on any axis are "
        "rejected, µm.")
    start_um: Vec3 = Field((0.0, 0.0, 0.0), description="Position at start-up, µm.")


class SimStrobeSettings(Settings):
    """Jetting physics, flash timing and the faults the simulated printhead can show."""

    drive_voltage_V: float = Field(42.0, description="Piezo drive voltage, V.")
    ref_voltage_V: float = Field(42.0, description="Voltage at which the fall speed is "
                                 "speed_at_ref_m_s, V.")
    speed_at_ref_m_s: float = Field(1.0, gt=0.0, description="Droplet fall speed at the "
                                    "reference voltage, m/s.")
    speed_per_volt_m_s: float = Field(0.05, description="Increase of the fall speed per volt "
                                      "of drive, m/s per V (paper: 40–44 V sweep).")
    tilt_x_deg: float = Field(0.2, description="Trajectory tilt from vertical toward +X at the "
                              "reference voltage, degrees (lateral speed does not change with "
                              "voltage).")
    tilt_y_deg: float = Field(-0.1, description="Trajectory tilt from vertical toward +Y, "
                              "degrees.")
    droplet_diameter_um: float = Field(60.0, gt=0.0, description="Droplet diameter, µm (its "
                                       "volume unless droplet_volume_pl is set).")
    position_jitter_um: float = Field(0.0, ge=0.0, description="σ of droplet-to-droplet "
                                      "position scatter per axis, µm.")
    speed_jitter_m_s: float = Field(0.0, ge=0.0, description="σ of droplet-to-droplet fall "
                                    "speed scatter, m/s.")
    delay_jitter_us: float = Field(0.0, ge=0.0, description="σ of the flash time about the "
                                   "commanded delay, µs.")
    satellite_probability: float = Field(0.0, ge=0.0, le=1.0, description="Probability that "
                                         "a droplet trails satellites.")
    satellite_count: int = Field(1, ge=0, le=10, description="Satellites behind a droplet "
                                 "that has them.")
    satellite_diameter_um: float = Field(15.0, gt=0.0, description="Satellite diameter, µm "
                                         "(its volume unless satellite_volume_pl is set).")
    satellite_gap_um: float = Field(80.0, gt=0.0, description="Centre-to-centre spacing of "
                                    "satellites trailing above the droplet, µm.")
    missing_probability: float = Field(0.0, ge=0.0, le=1.0, description="Probability that a "
                                       "jet produces no droplet.")
    drift_um_per_1000: Vec3 = Field((0.0, 0.0, 0.0), description="Slow drift of the droplet "
                                    "position per 1000 droplets jetted, per axis, µm.")
    drive_step_V: float = Field(0.0, description="A step of the drive voltage nobody commanded "
                                "(a failing driver), V, from drive_step_at_droplet on.")
    drive_step_at_droplet: int | None = Field(None, ge=1, description="Droplet number (counted "
                                              "from 1 at start-up) of the drive step; None: no "
                                              "step.")
    clog_at_droplet: int | None = Field(None, ge=1, description="Droplet number from which the "
                                        "nozzle is clogged and jets nothing; None: never.")
    droplet_volume_pl: float | None = Field(
        None, gt=0.0, description="Droplet volume at the reference voltage, pL (1 pL = 1000 "
        "µm³); None: the sphere of droplet_diameter_um.")
    volume_per_volt_pl: float = Field(
        0.0, description="Change of the droplet volume per volt of drive above ref_voltage_V "
        "(the uncommanded drive_step_V included), pL per V; a drive that takes it to 0 jets "
        "nothing.")
    droplet_aspect: float = Field(
        1.0, gt=0.0, le=5.0, description="Shape at rest: a spheroid with a vertical axis, "
        "vertical ÷ horizontal semi-axis (1: a sphere; the volume is kept).")
    aspect_amplitude: float = Field(
        0.0, ge=0.0, lt=1.0, description="Relative amplitude of the aspect's oscillation "
        "after break-off: aspect = droplet_aspect·(1 + A·e^(−t/decay)·cos(2πt/period)), t "
        "from break-off (from the pulse when there is none); 0: no oscillation.")
    oscillation_period_us: float = Field(
        60.0, gt=0.0, description="Period of the aspect's oscillation, µs (the n = 2 "
        "Rayleigh mode: ~60 µs for a 60 µm droplet of a water-like ink).")
    oscillation_decay_us: float = Field(
        100.0, gt=0.0, description="Time constant of the oscillation's viscous decay, µs.")
    break_off_us: float | None = Field(
        None, ge=0.0, description="Time after the pulse at which the ligament breaks, µs: at "
        "earlier delays a tail joins the droplet to the nozzle tip and satellites have not "
        "formed. None or 0: the droplet is never attached.")
    ligament_diameter_um: float = Field(
        10.0, gt=0.0, description="Diameter of the tail (a cylinder from the nozzle tip to "
        "the droplet) before break-off, µm.")
    satellite_volume_pl: float | None = Field(
        None, gt=0.0, description="Volume of each satellite, pL; None: the sphere of "
        "satellite_diameter_um.")
    satellite_speed_ratio: float = Field(
        1.0, gt=0.0, le=3.0, description="A satellite's velocity ÷ the main droplet's: 1 keeps "
        "it satellite_gap_um behind; < 1 it falls behind, > 1 it catches up from its gap at "
        "break-off (at the pulse when none is set) and, once it reaches the droplet, merges "
        "into it (its volume is then the droplet's). At break-off the satellites sit "
        "satellite_gap_um apart behind the droplet (keep satellite_count × satellite_gap_um "
        "within the ligament there).")
    max_delay_us: float = Field(20000.0, gt=0.0, description="Longest delay the timing "
                                "controller can produce, µs; longer ones are rejected.")
    max_pulse_width_us: float = Field(100.0, gt=0.0, description="Longest flash, µs.")
    # A head of many nozzles (the config's head section; each needs one, see devices.py).
    nozzle_speed_spread_m_s: float = Field(
        0.0, ge=0.0, le=0.5, description="Head: σ of the nozzles' speeds about the nominal, "
        "m/s (drawn once per nozzle from the seed).")
    nozzle_angle_spread_deg: float = Field(
        0.0, ge=0.0, le=10.0, description="Head: σ of each nozzle's trajectory angle about "
        "the strobe's tilt, per axis, degrees.")
    nozzle_volume_spread: float = Field(
        0.0, ge=0.0, le=0.3, description="Head: relative σ of the nozzles' droplet volumes "
        "(0.01: 1 %).")
    dead_nozzles: list[str] = Field(
        default_factory=list, description="Head: nozzles that never jet, e.g. [A7, B3].")
    weak_nozzles: dict[str, float] = Field(
        default_factory=dict, description="Head: nozzle id → factor (0 < f < 1) on its speed "
        "and volume, e.g. {A5: 0.7}.")
    misdirected_nozzles: dict[str, tuple[float, float]] = Field(
        default_factory=dict, description="Head: nozzle id → extra trajectory tilt [toward "
        "+X, toward +Y], degrees, e.g. {A9: [1.5, 0]}.")
    crosstalk_speed_m_s: float = Field(
        0.0, ge=-0.5, le=0.5, description="Head: change of a fired nozzle's speed per fired "
        "immediate neighbour (same row, number ± 1), m/s.")

    @field_validator("dead_nozzles")
    @classmethod
    def _dead_ids(cls, ids: list[str]) -> list[str]:
        for nozzle_id in ids:
            parse_nozzle_id(nozzle_id)
        return ids

    @field_validator("weak_nozzles")
    @classmethod
    def _weak_factors(cls, weak: dict[str, float]) -> dict[str, float]:
        for nozzle_id, factor in weak.items():
            parse_nozzle_id(nozzle_id)
            if not (0.0 < factor < 1.0):
                raise ValueError(f"{nozzle_id}: a weak nozzle's factor must be in (0, 1), "
                                 f"got {factor!r}")
        return weak

    @field_validator("misdirected_nozzles")
    @classmethod
    def _misdirections(cls, tilts: dict) -> dict:
        for nozzle_id, tilt in tilts.items():
            parse_nozzle_id(nozzle_id)
            if not all(math.isfinite(t) and abs(t) < 45.0 for t in tilt):
                raise ValueError(f"{nozzle_id}: a misdirection must be two finite tilts "
                                 f"within ±45°, got {list(tilt)!r}")
        return tilts

    @model_validator(mode="after")
    def _one_fault_per_nozzle(self):
        # One state per nozzle: a nozzle planted twice would be reported as only one of them.
        planted = (("dead_nozzles", set(self.dead_nozzles)),
                   ("weak_nozzles", set(self.weak_nozzles)),
                   ("misdirected_nozzles", set(self.misdirected_nozzles)))
        for a, (key_a, ids_a) in enumerate(planted):
            for key_b, ids_b in planted[a + 1:]:
                both = sorted(ids_a & ids_b)
                if both:
                    raise ValueError(f"nozzle {both[0]} is planted in both {key_a} and "
                                     f"{key_b}; give each nozzle one fault")
        return self

    def head_only_settings(self) -> list[str]:
        """The head's settings this section changes from their defaults (a rig without a head
        section cannot honour them)."""
        return [k for k in HEAD_SETTINGS if getattr(self, k) != type(self).model_fields[k]
                .get_default(call_default_factory=True)]


class SimPrinterSettings(Settings):
    """The simulated printer's controller as a correction target."""

    apply_corrections: bool = Field(True, description="Apply correction events: move the head "
                                    "by dx/dy/dz and change the drive voltage by d_drive_V "
                                    "(false: receive and ignore them, an open loop).")


class SimCameraSettings(Settings):
    """Optics, lighting and sensor of the simulated camera with its mirror."""

    width_px: int = Field(640, ge=16, description="Frame width, px.")
    height_px: int = Field(480, ge=16, description="Frame height, px.")
    bit_depth: Literal[8, 16] = Field(8, description="8 for uint8 frames, 16 for uint16.")
    um_per_px: float = Field(2.5, gt=0.0, description="Object-space pixel size at the focus "
                             "plane, µm per px.")
    working_distance_mm: float = Field(50.0, gt=0.0, description="Entrance pupil to the aim "
                                       "point, mm.")
    aperture_mm: float = Field(1.9, ge=0.0, description="Entrance pupil diameter, mm: sets the "
                               "defocus (≈3 px σ in the mirror view, <1 px in the direct view).")
    focus_offset_um: float = Field(0.0, description="Focus plane beyond the aim point along "
                                   "the camera axis, µm.")
    psf_sigma_px: float = Field(0.5, ge=0.0, description="σ of the in-focus optical blur "
                                "(diffraction, aberrations), px.")
    aim_um: Vec3 = Field((0.0, 0.0, -550.0), description="World point the rig is aligned on, "
                         "µm: the droplet 550 µs (mid of 400–700 µs at 1 m/s) below a nozzle "
                         "at the stage origin, the calibration cube's centre.")
    mirror_angle_deg: float = Field(45.0, gt=10.0, lt=80.0, description="Nominal angle between "
                                    "the mirror plane and the camera axis, degrees.")
    mirror_yaw_error_deg: float = Field(0.2, description="Unnoticed error of the mirror angle "
                                        "about the vertical, degrees.")
    mirror_tilt_deg: float = Field(0.3, description="Unnoticed tilt of the mirror out of the "
                                   "vertical, degrees.")
    mirror_distance_um: float | None = Field(None, description="Distance from the aim point to "
                                             "the mirror plane, µm; default: placed so the "
                                             "mirror image is centred in the mirror view.")
    camera_roll_deg: float = Field(0.15, description="Camera roll about its optical axis, "
                                   "degrees.")
    mirror_reflectance: float = Field(0.8, gt=0.0, le=1.0, description="Fraction of light the "
                                      "mirror reflects (the mirror view is darker by it).")
    background_grey: float = Field(200.0, ge=0.0, le=255.0, description="Backlight grey level "
                                   "(0–255 scale) at the frame centre, direct view; in bright "
                                   "polarity the level droplet_contrast scales.")
    ground_grey: float = Field(10.0, ge=0.0, le=255.0, description="Bright polarity: grey "
                               "level (0–255) of the unlit ground.")
    droplet_contrast: float = Field(0.85, ge=0.0, le=1.0, description="Dark polarity: fraction "
                                    "of backlight the droplet blocks; bright: its brightness "
                                    "as a fraction of background_grey.")
    nozzle_contrast: float = Field(0.9, ge=0.0, le=1.0, description="Dark polarity: fraction "
                                   "of backlight the capillary blocks.")
    nozzle_glint: float = Field(0.12, ge=0.0, le=1.0, description="Bright polarity: the "
                                "capillary's faint brightness as a fraction of background_grey.")
    vignetting: float = Field(0.25, ge=0.0, lt=1.0, description="Fractional light fall-off at "
                              "the frame corners.")
    ambient_light: float = Field(0.0, ge=0.0, le=1.0, description="Unstrobed stray light inside "
                                 "the views, as a fraction of background_grey.")
    full_well_e: float = Field(10000.0, gt=0.0, description="Electrons at full scale (grey "
                               "255): sets the shot noise, e⁻.")
    read_noise_e: float = Field(12.0, ge=0.0, description="σ of the read noise, e⁻.")
    black_level_grey: float = Field(2.0, ge=0.0, le=255.0, description="ADC offset on every "
                                    "pixel, grey levels (0–255 scale).")
    nozzle_od_um: float = Field(150.0, gt=0.0, description="Outer diameter of the capillary at "
                                "its tip, µm.")
    nozzle_taper_deg: float = Field(5.0, ge=0.0, lt=45.0, description="Half-angle by which the "
                                    "capillary widens above its tip, degrees.")
    drop_frame_at_droplet: int | None = Field(
        None, ge=1, description="Droplet number (counted from 1 at start-up) whose flash the "
        "camera does not expose, as with a missed trigger: that grab times out and the strobe's "
        "flash count runs one ahead of the camera's exposure count. None: never.")
    double_frame_at_droplet: int | None = Field(
        None, ge=1, description="Droplet number whose flash the camera exposes twice, as with a "
        "double trigger, and hands over the second exposure: its exposure count runs one ahead "
        "of the strobe's flash count. None: never.")
    distortion_corner_px: float = Field(
        0.0, allow_inf_nan=False, description="Radial lens distortion, px: the radial shift "
        "of a point imaged at the frame corner (+ pincushion, − barrel), in both views (one "
        "lens), Brown model about the frame centre c: u_d = c + (u − c)(1 + k1·ρ²), ρ = "
        "|u − c|/1000 px, k1 = corner_px·1000²/r³, r = centre-to-corner radius (1 px on 640×480: "
        "k1 = 0.0157). 0: an exact pinhole.")

    @field_validator("distortion_corner_px")
    @classmethod
    def _distortion_keeps_the_frame_one_to_one(cls, value: float, info: ValidationInfo) -> float:
        # Barrel distortion folds the image over where 1 + 3·k1·ρ² ≤ 0; at the corner
        # k1·ρ² = shift/r, so the frame stays one-to-one only for shift > −r/3. (The frame size
        # is validated first, being declared first; if it failed, that error is reported.)
        w, h = info.data.get("width_px"), info.data.get("height_px")
        if w is None or h is None:
            return value
        r = corner_radius_px(w, h)
        if value <= -r / 3.0:
            raise ValueError(f"barrel distortion this strong folds the image over at the "
                             f"corners; it must stay above {-r / 3.0:.1f} px for a {w}×{h} "
                             f"frame")
        return value
