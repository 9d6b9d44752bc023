"""The ``sim`` stage, strobe and camera: a physically modelled rig, so dropwatch runs without
hardware. The three share one world per run (``context.shared["sim.world"]``)."""

from __future__ import annotations

from dropwatch import Registration, hookimpl

from .devices import SimCamera, SimPrinter, SimStage, SimStrobe
from .settings import SimCameraSettings, SimPrinterSettings, SimStageSettings, SimStrobeSettings


@hookimpl
def dropwatch_stages():
    yield Registration("sim", SimStage, SimStageSettings,
                       "Simulated stepper XYZ stage with backlash and positioning error.")


@hookimpl
def dropwatch_strobes():
    yield Registration("sim", SimStrobe, SimStrobeSettings,
                       "Simulated printhead and strobe: droplet flight, timing and jetting faults.")


@hookimpl
def dropwatch_cameras():
    yield Registration("sim", SimCamera, SimCameraSettings,
                       "Simulated camera with mirror: two defocused views, noise, nozzle tip.")


@hookimpl
def dropwatch_alarms():
    yield Registration("sim", SimPrinter, SimPrinterSettings,
                       "Simulated printer controller: applies corrections to the simulated head "
                       "offset and drive voltage.")
