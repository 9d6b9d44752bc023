"""The printer's own axes as dropwatch's stage: absolute G1 moves in mm, M400 to settle, M114 for
the position. No homing and no limits of its own: the firmware's soft endstops apply."""

from __future__ import annotations

import math

from dropwatch.api import RigContext, units

from .axes import AxisMap
from .link import Response, acquire, release
from .protocol import parse_position, reconcile
from .settings import GcodeStageSettings


class GcodeStage:
    def __init__(self, settings: GcodeStageSettings, context: RigContext) -> None:
        self.settings = settings
        self._axes = AxisMap(settings.axes_map)
        self._link = acquire(context, settings)
        if "G90" not in self._link.init_commands:  # after every (re)connect: moves are absolute
            self._link.init_commands.append("G90")
        self._commanded_mm: dict[str, float] | None = None

    def move_to(self, x_um: float, y_um: float, z_um: float) -> None:
        if not all(math.isfinite(v) for v in (x_um, y_um, z_um)):
            raise ValueError(f"gcode stage: cannot move to ({x_um}, {y_um}, {z_um})")
        target = {axis: units.um_to_mm(v)
                  for axis, v in self._axes.to_printer((x_um, y_um, z_um)).items()}
        words = " ".join(f"{axis}{mm:.4f}" for axis, mm in target.items())
        self._commanded_mm = None  # unknown until the printer has taken the move
        self._run(f"{self.settings.move_command} {words} F{self.settings.feedrate_mm_min:g}")
        self._commanded_mm = target

    def wait_settled(self, timeout_s: float) -> None:
        # M400's ok comes when the planner is empty; the caller's timeout bounds the whole wait.
        self._run("M400", timeout_s, timeout_s)

    def position_um(self) -> tuple[float, float, float]:
        response = self._run("M114")
        reported = parse_position(response.lines)
        if reported is None:
            raise RuntimeError(f"{self.settings.port}: no X/Y/Z position in the M114 reply "
                               f"{response.lines!r}")
        mm = reconcile(reported, self._commanded_mm)
        return tuple(units.mm_to_um(v) for v in self._axes.to_stage(mm))

    def close(self) -> None:
        release(self._link)

    def _run(self, cmd: str, timeout_s: float | None = None,
             max_wait_s: float | None = None) -> Response:
        s = self.settings
        response = self._link.command(cmd, timeout_s or s.timeout_s, max_wait_s or s.max_wait_s)
        if response.errors:  # the printer did not do it (unhomed, outside its limits, unknown)
            raise RuntimeError(f"{s.port}: the printer refused {cmd!r}: {response.errors[0]}")
        return response
