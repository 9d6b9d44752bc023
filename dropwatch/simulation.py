"""What a simulated plugin type can do for the evaluation, in the core's names.

The evaluation switches error sources off (the error budget, a droplet at rest) and sets
conditions (room light, mirror angle, injected faults) by these names; a plugin type that can
simulate them says so in its registration's ``simulation`` and maps each name to its own
settings, so the core never types a plugin's setting names.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping


class ErrorSource(enum.StrEnum):
    """An error source of a simulated rig that the evaluation switches off (the error budget, a
    droplet at rest); :attr:`role` is the role whose type switches it off."""

    SENSOR_NOISE = "sensor_noise"  # camera: read noise, shot noise and ADC quantisation
    LENS_DISTORTION = "lens_distortion"  # camera: the lens's distortion of both views
    STAGE_ERROR = "stage_error"  # stage: random positioning error and backlash
    DROPLET_JITTER = "droplet_jitter"  # strobe: droplet-to-droplet scatter (position, speed, time)

    @property
    def role(self) -> str:
        return _ROLE_OF[self]


class Condition(enum.StrEnum):
    """A condition of a simulated rig that the evaluation sets, in the units its name carries;
    :attr:`role` is the role whose type sets it."""

    AMBIENT_LIGHT = "ambient_light"  # camera: unstrobed light, fraction (0–1) of the backlight
    MIRROR_ANGLE_DEG = "mirror_angle_deg"  # camera: mirror plane to camera axis, degrees
    NOZZLE_DRIFT_UM_PER_1000 = "nozzle_drift_um_per_1000"  # strobe: (x, y, z) µm per 1000 droplets
    DRIVE_STEP_V = "drive_step_V"  # strobe: a drive-voltage step nobody commanded, V
    DRIVE_STEP_AT_DROPLET = "drive_step_at_droplet"  # strobe: its droplet number (from 1), or None
    CLOG_AT_DROPLET = "clog_at_droplet"  # strobe: droplet number the nozzle clogs at, or None
    DROPLET_DIAMETER_UM = "droplet_diameter_um"  # strobe: the droplet's equivalent sphere, µm
    DROPLET_VOLUME_PL = "droplet_volume_pl"  # strobe: its volume, pL, or None: from the diameter
    DROPLET_ASPECT = "droplet_aspect"  # strobe: a spheroid's vertical ÷ horizontal axis at rest
    ASPECT_AMPLITUDE = "aspect_amplitude"  # strobe: the aspect's oscillation after break-off

    @property
    def role(self) -> str:
        return _ROLE_OF[self]


_ROLE_OF = {ErrorSource.SENSOR_NOISE: "camera", ErrorSource.LENS_DISTORTION: "camera",
            ErrorSource.STAGE_ERROR: "stage", ErrorSource.DROPLET_JITTER: "strobe",
            Condition.AMBIENT_LIGHT: "camera", Condition.MIRROR_ANGLE_DEG: "camera",
            Condition.NOZZLE_DRIFT_UM_PER_1000: "strobe", Condition.DRIVE_STEP_V: "strobe",
            Condition.DRIVE_STEP_AT_DROPLET: "strobe", Condition.CLOG_AT_DROPLET: "strobe",
            Condition.DROPLET_DIAMETER_UM: "strobe", Condition.DROPLET_VOLUME_PL: "strobe",
            Condition.DROPLET_ASPECT: "strobe", Condition.ASPECT_AMPLITUDE: "strobe"}


@dataclass(frozen=True)
class Simulation:
    """What a simulated type can do for the evaluation, in the core's names; the plugin maps
    them to its own settings (a registration without one is not simulated: a device, a replay).

    ``error_sources``: each :class:`ErrorSource` of the type's role it can switch off → the
    settings change that does it (a partial YAML section of the type, merged into the config's).
    ``conditions``: each :class:`Condition` of the type's role it can set → the name of its
    setting that takes the condition's value, in the condition's units. ``applies_corrections``
    (alarm types): the type is a simulated printer that applies ``correction`` events to the
    simulated head and drive of its plugin's strobe, so the loop closes without hardware.
    A type declares only what it supports; names the core does not define are an error.
    """

    error_sources: Mapping[ErrorSource, Mapping[str, Any]] = field(default_factory=dict)
    conditions: Mapping[Condition, str] = field(default_factory=dict)
    applies_corrections: bool = False

    def __post_init__(self) -> None:
        # Checked and frozen here, so a misspelt name fails when the plugin loads.
        sources = {_known(ErrorSource, k): dict(v) for k, v in self.error_sources.items()}
        conditions = {_known(Condition, k): str(v) for k, v in self.conditions.items()}
        object.__setattr__(self, "error_sources", MappingProxyType(sources))
        object.__setattr__(self, "conditions", MappingProxyType(conditions))


def _known(kind: type[enum.StrEnum], name: str):
    try:
        return kind(name)
    except ValueError:
        raise ValueError(f"{kind.__name__} {name!r} is not one the core defines; known: "
                         f"{', '.join(m.value for m in kind)}") from None
