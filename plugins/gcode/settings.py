"""The YAML sections of the gcode stage and the gcode alarm target. Both talk to the printer
through one serial port (a stage and an alarm section naming the same port share it)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, ValidationInfo, field_validator

from dropwatch.api import EventKind, Settings

from .axes import IDENTITY, check_axes_map
from .templates import (ABSOLUTE_FIELDS, DRIVE_FIELDS, EVENT_FIELDS, OFFSET_FIELDS, PRESETS,
                        RELATIVE_FIELDS, check, placeholders)

Vec3 = tuple[float, float, float]


class GcodeLinkSettings(Settings):
    """The serial link, common to the stage and the alarm target."""

    port: str = Field(description="Serial port of the printer: /dev/ttyACM0, /dev/ttyUSB0, or a "
                      "stable udev name such as /dev/serial/by-id/… (required).")
    baudrate: int = Field(115200, gt=0, description="Baud rate; must match the firmware's "
                          "(ignored by USB CDC ports).")
    line_numbers: bool = Field(True, description="Send N<n> … *<checksum> lines and honour "
                               "Resend requests; off sends bare commands.")
    timeout_s: float = Field(5.0, gt=0, description="Longest silence while waiting for a "
                             "command's ok, s; each busy keepalive starts it again. Keep it above "
                             "Marlin's 2 s keepalive interval.")
    max_wait_s: float = Field(600.0, gt=0, description="Longest wait for one ok in all, however "
                              "many busy keepalives arrive, s.")
    connect_delay_s: float = Field(2.0, ge=0, description="Wait after opening the port before "
                                   "the first command, s: 8-bit boards reset when the port opens "
                                   "and miss what comes during their boot.")
    axes_map: dict[str, str] = Field(dict(IDENTITY), description="Printer axis for each stage "
                                     "axis, optionally negated: {x: X, y: -Y, z: Z}.")

    @field_validator("axes_map")
    @classmethod
    def _axes(cls, value: dict[str, str]) -> dict[str, str]:
        return check_axes_map(value)


class GcodeStageSettings(GcodeLinkSettings):
    """The printer's own axes as dropwatch's stage: G90, G1 moves, M400, M114."""

    feedrate_mm_min: float = Field(600.0, gt=0, description="Feed rate of stage moves, mm/min "
                                   "(the F word).")
    move_command: Literal["G0", "G1"] = Field("G1", description="Move command: G1 (feed rate "
                                              "honoured) or G0.")


class GcodeAlarmSettings(GcodeLinkSettings):
    """Fixed G-code per event kind, and the corrections the core plans (clamped to these
    limits, spaced by min_interval_s, counted once acknowledged) as offsets and drive steps."""

    flavor: Literal["marlin", "rrf", "klipper", "custom"] = Field(
        "marlin", description="Firmware; picks the offset_template preset: marlin `M206 X… Y…` "
        "(absolute offset), rrf `G10 P<tool> X… Y…` (absolute), klipper "
        "`SET_GCODE_OFFSET X=… Y=…` (absolute); custom has no preset.")
    on_event: dict[str, str] = Field({}, description="G-code template per event kind, e.g. "
                                     "{out_of_tolerance: M25}; placeholders: {cycle}, {tool}. "
                                     "Kinds left out are ignored.")
    corrections: bool = Field(False, description="Send correction events to the printer as "
                              "offsets (offset_template) and drive-voltage steps "
                              "(drive_template); off: corrections are ignored.")
    offset_template: str | None = Field(None, validate_default=True, description="G-code "
                                        "template for a correction (default: the flavor's "
                                        "preset); placeholders: {offset_x_mm} {offset_y_mm} "
                                        "{offset_z_mm} (the absolute offset: the template is "
                                        "absolute, safe to send again) or {dx_mm} {dy_mm} "
                                        "{dz_mm} (the step: relative, never sent twice: a step "
                                        "whose answer was lost is parked unless the template "
                                        "has {seq} for a printer macro that skips a repeat), "
                                        "{seq}, {tool}, {cycle}.")
    tool: int = Field(0, ge=0, description="Tool number for {tool} (RRF G10 P).")
    max_step_um: float = Field(5.0, gt=0, description="Largest correction sent per axis in one "
                               "step, µm; larger ones are cut to it.")
    max_offset_um: float = Field(100.0, gt=0, description="Largest running offset per axis away "
                                 "from the ledger's base (the offset read back when it began, "
                                 "else base_offset_um), µm; steps beyond it are cut.")
    min_interval_s: float = Field(10.0, ge=0, description="Least time between two corrections "
                                  "sent, s; a correction arriving sooner waits (it is never "
                                  "dropped; the closed loop proposes none while it waits).")
    base_offset_um: Vec3 = Field((0.0, 0.0, 0.0), description="The printer's offset (X, Y, Z) "
                                 "when the ledger begins, µm, for a firmware that cannot report "
                                 "it (Marlin and RRF do: their report is taken instead).")
    drive_template: str | None = Field(None, description="G-code template for the drive-"
                                       "voltage part of a correction, sent when its d_drive_V is "
                                       "not 0 (default None: that part is not sent, with one "
                                       "warning per run). No firmware has a standard command, "
                                       "so there is no preset: e.g. a Klipper macro `SET_DRIVE "
                                       "DELTA={d_drive_V:.3f}`, or an RRF macro behind a free "
                                       "M-code `M1001 D{d_drive_V:.3f}`. Placeholders: "
                                       "{d_drive_V} (the step, V: relative, so a correction whose "
                                       "answer was lost is parked, not sent twice, unless a "
                                       "template has {seq}), {drive_offset_V} (the running "
                                       "change since start, V), {seq}, {tool}, {cycle}.")
    max_drive_step_V: float = Field(1.0, gt=0, description="Largest drive-voltage step sent in "
                                    "one correction, V; larger ones are cut to it.")
    max_drive_offset_V: float = Field(5.0, gt=0, description="Largest running drive-voltage "
                                      "change away from the voltage when the ledger began, V; "
                                      "steps beyond it are cut.")

    @field_validator("on_event")
    @classmethod
    def _on_event(cls, value: dict[str, str]) -> dict[str, str]:
        kinds = [k.value for k in EventKind if k is not EventKind.CORRECTION]
        for kind, template in value.items():
            if kind == EventKind.CORRECTION.value:
                raise ValueError("correction: corrections use offset_template and "
                                 "corrections: true, not on_event")
            if kind not in kinds:
                raise ValueError(f"{kind!r} is not an event kind; valid kinds: {', '.join(kinds)}")
            try:
                check(template, EVENT_FIELDS)
            except ValueError as exc:
                raise ValueError(f"{kind}: {exc}") from None
        return value

    @field_validator("offset_template")
    @classmethod
    def _offset(cls, value: str | None, info: ValidationInfo) -> str | None:
        if value is None:
            if info.data.get("flavor") == "custom" and info.data.get("corrections"):
                raise ValueError("flavor custom has no preset: give an offset_template, or set "
                                 "corrections: false")
            return None
        check(value, OFFSET_FIELDS)
        used = placeholders(value)
        if used & ABSOLUTE_FIELDS and used & RELATIVE_FIELDS:
            raise ValueError("use either {offset_*_mm} (absolute) or {d*_mm} (relative "
                             "steps), not both: a retry of a mixed template is neither safe "
                             "nor refusable")
        if not used & (ABSOLUTE_FIELDS | RELATIVE_FIELDS):
            raise ValueError("has no {offset_x_mm}-style or {dx_mm}-style placeholder: it "
                             "would send no head offset")
        return value

    @field_validator("drive_template")
    @classmethod
    def _drive(cls, value: str | None) -> str | None:
        return None if value is None else check(value, DRIVE_FIELDS)

    def offset_lines_template(self) -> str | None:
        return self.offset_template or PRESETS.get(self.flavor)

    def correction_mode(self) -> str:
        """absolute when sending a correction again is harmless: the offset template sends the
        running offset and the drive template no {d_drive_V} step; else relative."""
        used = placeholders(self.offset_lines_template() or "")
        steps_drive = "d_drive_V" in placeholders(self.drive_template or "")
        return "absolute" if used & ABSOLUTE_FIELDS and not steps_drive else "relative"
