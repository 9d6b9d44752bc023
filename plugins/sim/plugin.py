"""The ``sim`` stage, strobe and camera: a physically modelled rig, so dropwatch runs without
hardware. The three share one world per run (``context.shared["sim.world"]``)."""

from __future__ import annotations

from dropwatch.api import (Condition, ErrorSource, Registration, Simulation, SweepSetting,
                           hookimpl)

from .devices import SimCamera, SimPrinter, SimStage, SimStrobe, sim_strobe
from .settings import SimCameraSettings, SimPrinterSettings, SimStageSettings, SimStrobeSettings

# What the evaluation may ask of each type (dropwatch.api.Simulation): the core's error sources
# and conditions in this plugin's settings.
STAGE = Simulation(error_sources={
    ErrorSource.STAGE_ERROR: {"position_error_um": 0.0, "backlash_um": [0.0, 0.0, 0.0]}})
STROBE = Simulation(
    error_sources={ErrorSource.DROPLET_JITTER: {"position_jitter_um": 0.0,
                                                "speed_jitter_m_s": 0.0, "delay_jitter_us": 0.0}},
    conditions={Condition.NOZZLE_DRIFT_UM_PER_1000: "drift_um_per_1000",
                Condition.DRIVE_STEP_V: "drive_step_V",
                Condition.DRIVE_STEP_AT_DROPLET: "drive_step_at_droplet",
                Condition.CLOG_AT_DROPLET: "clog_at_droplet",
                Condition.DROPLET_DIAMETER_UM: "droplet_diameter_um",
                Condition.DROPLET_VOLUME_PL: "droplet_volume_pl",
                Condition.DROPLET_ASPECT: "droplet_aspect",
                Condition.ASPECT_AMPLITUDE: "aspect_amplitude"})
CAMERA = Simulation(
    # Shot noise is negligible at a huge full well, and 16 bits leave no quantisation.
    error_sources={ErrorSource.SENSOR_NOISE: {"read_noise_e": 0.0, "full_well_e": 1e9,
                                              "bit_depth": 16},
                   ErrorSource.LENS_DISTORTION: {"distortion_corner_px": 0.0}},
    conditions={Condition.AMBIENT_LIGHT: "ambient_light",
                Condition.MIRROR_ANGLE_DEG: "mirror_angle_deg"})
PRINTER = Simulation(applies_corrections=True)


@hookimpl
def dropwatch_stages():
    yield Registration("sim", SimStage, SimStageSettings,
                       "Simulated stepper XYZ stage with backlash and positioning error.",
                       simulation=STAGE, process_safe=True)


@hookimpl
def dropwatch_strobes():
    yield Registration("sim", sim_strobe, SimStrobeSettings,
                       "Simulated printhead and strobe: droplet flight, timing and jetting "
                       "faults; with a head: section, every nozzle of the head.",
                       simulation=STROBE, process_safe=True)


@hookimpl
def dropwatch_cameras():
    yield Registration("sim", SimCamera, SimCameraSettings,
                       "Simulated camera with mirror: two defocused views, noise, nozzle tip.",
                       simulation=CAMERA, process_safe=True)


@hookimpl
def dropwatch_alarms():
    yield Registration("sim", SimPrinter, SimPrinterSettings,
                       "Simulated printer controller: applies corrections to the simulated head "
                       "offset and drive voltage.", simulation=PRINTER, process_safe=True)


@hookimpl
def dropwatch_sweep_settings(role, obj):
    """The sim strobe's drive voltage, for ``dropwatch sweep``'s jetting window."""
    if role == "strobe" and isinstance(obj, SimStrobe):
        return [SweepSetting("drive_voltage_V", "piezo drive voltage, V",
                             obj.set_drive_voltage_V, obj.drive_voltage_V)]
    return None
