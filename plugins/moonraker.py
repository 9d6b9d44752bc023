"""The ``moonraker`` stage and alarm: a Klipper printer driven through Moonraker's HTTP API.

As a stage it moves the printer's own axes (``G90`` + ``G1``, then ``M400`` to wait) and reads
the position back from ``/printer/objects/query``. As an alarm target it runs one configured
G-code script per event kind, e.g. ``PAUSE`` when a droplet is out of tolerance, and turns
``correction`` events into ``SET_GCODE_OFFSET … _ADJUST=`` (and, through a macro of the
printer's, drive-voltage steps), each step clamped and rate-limited. A part of a correction the
script has no placeholder for is not counted as sent: it is left out, with one warning per run.

Templates are checked when the config is loaded: only the numeric placeholders of
:data:`FIELDS` exist, so nothing an event carries as text can reach the printer. Klipper answers
an unknown command with a console line, not an error, so a misspelt ``PAUS`` would be silently
ignored: the alarm therefore checks every command of its scripts against the printer's
``gcode.commands`` list when it starts (or, if the printer is down then, before the first event).
"""

from __future__ import annotations

import difflib
import logging
import math
import os
import time
from typing import Callable, Literal

from pydantic import Field, field_validator

from dropwatch.api import (Event, EventKind, Governor, RecentEvents, Registration, RigContext,
                           Settings, correction_numbers, hookimpl, units)

from .moonraker_http import MoonrakerClient, MoonrakerError
from .moonraker_scripts import (DEFAULT_SCRIPTS, DRIVE_FIELDS, FIELDS, OFFSET_FIELDS,
                                check_template, placeholders, script_commands)

log = logging.getLogger(__name__)

REMEMBERED_EVENTS = 4096  # event ids kept to skip a redelivered event (the core is at-least-once)


class MoonrakerSettings(Settings):
    url: str = Field("http://localhost:7125", description="Moonraker's address: "
                     "http(s)://host[:port][/prefix].")
    api_key: str | None = Field(None, description="Moonraker API key, sent as X-Api-Key "
                                "(prefer api_key_env: the config is copied into the record).")
    api_key_env: str | None = Field(None, description="Name of an environment variable holding "
                                    "the API key; used when api_key is not given.")
    timeout_s: float = Field(10.0, gt=0, description="Longest wait for each connect, send and "
                             "answer, s.")

    @field_validator("url")
    @classmethod
    def _check_url(cls, url: str) -> str:
        MoonrakerClient(url)  # raises ValueError for anything but http(s)://host…
        return url

    def client(self) -> MoonrakerClient:
        key = self.api_key
        if key is None and self.api_key_env is not None:
            key = os.environ.get(self.api_key_env)
            if not key:
                raise ValueError(f"api_key_env: environment variable {self.api_key_env} is "
                                 "not set")
        return MoonrakerClient(self.url, key, self.timeout_s)


class MoonrakerStageSettings(MoonrakerSettings):
    speed_mm_s: float = Field(5.0, ge=0.1, description="Feed rate of stage moves, mm/s "
                              "(sent as F in mm/min).")
    position_source: Literal["toolhead", "gcode_move"] = Field(
        "toolhead", description="toolhead: toolhead.position (machine coordinates, G-code "
        "offsets included); gcode_move: gcode_move.gcode_position (the G1 frame).")


class MoonrakerAlarmSettings(MoonrakerSettings):
    scripts: dict[str, str] = Field(
        default_factory=lambda: dict(DEFAULT_SCRIPTS),
        description="G-code script per event kind (default: PAUSE on out_of_tolerance and "
        "nozzle_fault, SET_GCODE_OFFSET X_ADJUST/Y_ADJUST on correction); kinds not listed, "
        "e.g. process_drift or correction_limit, are ignored. Placeholders: {cycle}, {t_s}; for "
        "correction also {dx_um} {dy_um} {dz_um} {dx_mm} {dy_mm} {dz_mm} (the head step) and "
        "{d_drive_V} (the drive-voltage step, V) {drive_offset_V} (the running drive-voltage "
        "change since start, V), after clamping, with a format spec such as {dx_mm:.4f}. Klipper "
        "has no drive-voltage command: use a gcode_macro of the printer, e.g. SET_DRIVE "
        "DELTA={d_drive_V:.3f}.")
    max_step_um: float = Field(10.0, gt=0, description="Each axis of one correction is "
                               "clamped to ±max_step_um, µm.")
    max_drive_step_V: float = Field(1.0, gt=0, description="The drive-voltage step of one "
                                    "correction is clamped to ±max_drive_step_V, V.")
    max_drive_offset_V: float = Field(5.0, gt=0, description="The running drive-voltage change "
                                      "stays within ±max_drive_offset_V of the voltage at "
                                      "start, V; steps beyond it are cut (an overdriven piezo "
                                      "head can be damaged).")
    min_interval_s: float = Field(5.0, ge=0, description="A correction less than this long "
                                  "after the last one applied is skipped, s.")
    check_commands: bool = Field(True, description="Check every command of the scripts "
                                 "against the printer's gcode.commands list at start-up.")

    @field_validator("scripts")
    @classmethod
    def _check_scripts(cls, scripts: dict[str, str]) -> dict[str, str]:
        kinds = [k.value for k in EventKind]
        for kind, template in scripts.items():
            if kind not in kinds:
                raise ValueError(f"{kind}: not an event kind; valid: {', '.join(kinds)}")
            check_template(EventKind(kind), template)
        return scripts


class MoonrakerStage:
    """Absolute moves in the printer's axes: stage µm = printer mm × 1000."""

    def __init__(self, settings: MoonrakerStageSettings, context: RigContext) -> None:
        self.client = settings.client()
        self._feed_mm_min = settings.speed_mm_s * 60.0
        self._object, self._attr = {"toolhead": ("toolhead", "position"),
                                    "gcode_move": ("gcode_move", "gcode_position")
                                    }[settings.position_source]

    def move_to(self, x_um: float, y_um: float, z_um: float) -> None:
        if not all(math.isfinite(v) for v in (x_um, y_um, z_um)):
            raise ValueError(f"moonraker stage: cannot move to {(x_um, y_um, z_um)} µm")
        x, y, z = (units.um_to_mm(float(v)) for v in (x_um, y_um, z_um))
        # G1 returns once Klipper has queued the move; wait_settled's M400 waits for it to end.
        self.client.script(f"G90\nG1 X{x:.4f} Y{y:.4f} Z{z:.4f} F{self._feed_mm_min:.0f}")

    def wait_settled(self, timeout_s: float) -> None:
        try:
            self.client.script("M400", timeout_s=timeout_s)
        except TimeoutError as exc:
            raise TimeoutError(f"moonraker stage: move not finished after {timeout_s:g} s "
                               f"(M400 still waiting): {exc}") from exc

    def position_um(self) -> tuple[float, float, float]:
        status = self.client.query({self._object: [self._attr]})
        position = status.get(self._object, {}).get(self._attr)
        try:
            x, y, z = (units.mm_to_um(float(p)) for p in position[:3])
        except (TypeError, ValueError):
            raise MoonrakerError(f"{self._object}.{self._attr} is {position!r}, not a "
                                 "position") from None
        return x, y, z

    def close(self) -> None:
        pass


class MoonrakerAlarm:
    def __init__(self, settings: MoonrakerAlarmSettings, context: RigContext,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.client = settings.client()
        self.settings = settings
        # Klipper's X_ADJUST is relative, so no running-offset bound: only the head step is
        # clamped. The drive voltage's running change is bounded: overdriving can damage a head.
        self.governor = Governor(max_step_um=settings.max_step_um, max_offset_um=math.inf,
                                 min_interval_s=settings.min_interval_s,
                                 base_offset_um=(0.0, 0.0, 0.0), clock=clock,
                                 max_drive_step_V=settings.max_drive_step_V,
                                 max_drive_offset_V=settings.max_drive_offset_V)
        used = placeholders(settings.scripts.get(EventKind.CORRECTION.value, ""))
        # The parts of a correction its script can carry; a part it cannot is never counted.
        self._sends = {"head": bool(used & set(OFFSET_FIELDS)),
                       "drive": bool(used & set(DRIVE_FIELDS))}
        self._warned: set[str] = set()
        self._inflight: tuple[str | None, dict] | None = None
        self._done = RecentEvents(REMEMBERED_EVENTS)
        self._checked = not settings.check_commands
        if not self._checked:
            try:
                self._check_commands()
            except (ConnectionError, TimeoutError) as exc:  # down now: check before first use
                log.warning("moonraker alarm: %s; its scripts are checked once it answers", exc)

    def _check_commands(self) -> None:
        status = self.client.query({"gcode": ["commands"]})
        known = status.get("gcode", {}).get("commands")
        if not isinstance(known, dict):
            log.warning("moonraker alarm: this Klipper does not list gcode.commands; scripts "
                        "not checked")
        else:
            for kind, template in self.settings.scripts.items():
                sample = template.format(**FIELDS[EventKind(kind)])
                for cmd in script_commands(sample):
                    if cmd not in known:
                        near = difflib.get_close_matches(cmd, list(known), n=3)
                        hint = f"; did you mean {', '.join(near)}?" if near else ""
                        raise ValueError(f"scripts.{kind}: {cmd} is not a G-code command "
                                         f"of this printer (Klipper ignores unknown commands)"
                                         f"{hint}")
        self._checked = True

    def deliver(self, event: Event) -> None:
        template = self.settings.scripts.get(event.kind.value)
        if template is None:
            return
        event_id = event.details.get("event_id")
        if event_id in self._done:
            return  # redelivered after it was accepted: a second run would act twice
        if not self._checked:
            self._check_commands()
        values: dict[str, float] | None = {"cycle": int(event.cycle), "t_s": float(event.t_s)}
        if event.kind is EventKind.CORRECTION:
            values = self._correction(event, values)
        if values is not None:
            self.client.script(template.format(**values))
            self._inflight = None
        self._done.add(event_id)

    def _correction(self, event: Event, values: dict) -> dict | None:
        """The clamped correction fields, or None when it is skipped (too soon, or invalid). A
        retry of the correction in flight gets the values it was first given."""
        event_id = event.details.get("event_id")
        if self._inflight is not None and event_id is not None and self._inflight[0] == event_id:
            self.governor.touch()
            return self._inflight[1]
        try:
            numbers = correction_numbers(event.details)
        except ValueError as exc:
            log.error("moonraker alarm: correction of cycle %d dropped: %s", event.cycle, exc)
            return None
        proposed = {axis.upper(): numbers[f"d{axis}_um"] for axis in "xyz"}
        d_drive = numbers["d_drive_V"]
        if any(proposed.values()) and not self._sends["head"]:
            self._warn_once("head", event, "the head step (no {dx_mm}/{dy_mm}/… placeholder)")
            proposed = {}
        if d_drive and not self._sends["drive"]:
            self._warn_once("drive", event, f"the drive-voltage step of {d_drive:+.3f} V (no "
                            "{d_drive_V}/{drive_offset_V} placeholder)")
            d_drive = 0.0
        step, why = self.governor.admit(proposed, d_drive_V=d_drive)
        if step is None:
            log.info("moonraker alarm: correction of cycle %d skipped: %s", event.cycle, why)
            return None
        if step.clamped:
            log.warning("moonraker alarm: correction of cycle %d clamped to %s µm, %+.3f V "
                        "(max_step_um, max_drive_step_V, max_drive_offset_V)", event.cycle,
                        step.d_um, step.d_drive_V)
        for axis in "xyz":
            d_um = step.d_um[axis.upper()]
            values[f"d{axis}_um"], values[f"d{axis}_mm"] = d_um, units.um_to_mm(d_um)
        values["d_drive_V"], values["drive_offset_V"] = step.d_drive_V, step.drive_offset_V
        self._inflight = (event_id, values)
        return values

    def _warn_once(self, part: str, event: Event, what: str) -> None:
        if part not in self._warned:  # every correction may carry it: say it once per run
            self._warned.add(part)
            log.warning("moonraker alarm: correction of cycle %d: %s is not sent, the "
                        "scripts.correction template has no place for it (logged once)",
                        event.cycle, what)

    def close(self) -> None:
        pass


@hookimpl
def dropwatch_stages():
    yield Registration("moonraker", MoonrakerStage, MoonrakerStageSettings,
                       "A Klipper printer's axes through Moonraker (G1 moves, M400, position).")


@hookimpl
def dropwatch_alarms():
    yield Registration("moonraker", MoonrakerAlarm, MoonrakerAlarmSettings,
                       "G-code scripts per event to a Klipper printer through Moonraker "
                       "(PAUSE, clamped SET_GCODE_OFFSET corrections).")
