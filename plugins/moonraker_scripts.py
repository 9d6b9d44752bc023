"""The moonraker alarm's G-code templates: which placeholders exist, and checking them.

A template is a ``str.format`` string whose only fields are the numbers listed in :data:`FIELDS`
for its event kind, so an event's text (messages, file names) can never become G-code. Each
field is checked with a sample value of its type, so a bad format spec fails at config load,
not at the first event, and its spec for what any value renders as (:mod:`.template_text`): a
field never renders a line break (``{cycle:\\n>12}`` would split one command in two).
"""

from __future__ import annotations

import re
import string

from dropwatch.api import EventKind

from .template_text import check_literal, check_spec

COMMON_FIELDS = {"cycle": 1, "t_s": 1.0}  # name → a sample value of its type, for checking specs
STEP_FIELDS = {f"d{a}_{u}": 1.0 for a in "xyz" for u in ("um", "mm")}  # the head step
ABSOLUTE_FIELDS = {f"offset_{a}_{u}": 1.0 for a in "xyz" for u in ("um", "mm")}  # offset after it
OFFSET_FIELDS = {**STEP_FIELDS, **ABSOLUTE_FIELDS}  # every head placeholder
DRIVE_FIELDS = {"d_drive_V": 1.0, "drive_offset_V": 1.0}  # the drive-voltage step, running change
# seq: the correction's number across runs, for a macro that skips one it has seen
CORRECTION_FIELDS = {**OFFSET_FIELDS, **DRIVE_FIELDS, "seq": 1}
# Every kind, the new ones included, may have a script; only correction has more than the common
# fields (the others' details are text or lists, which never reach the printer).
FIELDS = {kind: {**COMMON_FIELDS, **(CORRECTION_FIELDS if kind is EventKind.CORRECTION else {})}
          for kind in EventKind}
# A clogged nozzle ruins the print like a droplet out of tolerance does, and no correction helps:
# pause. process_drift (the corrections handle it) and correction_limit (reported; if the error
# grows, out_of_tolerance pauses) run nothing unless configured.
DEFAULT_SCRIPTS = {"out_of_tolerance": "PAUSE", "nozzle_fault": "PAUSE",
                   "correction": "SET_GCODE_OFFSET X={offset_x_mm:.4f} Y={offset_y_mm:.4f}"}


def check_template(kind: EventKind, template: str) -> None:
    """Raise ValueError unless ``template`` only uses ``kind``'s numeric fields."""
    allowed = FIELDS[kind]
    if not template.strip():
        raise ValueError(f"{kind.value}: empty script")
    try:
        parsed = list(string.Formatter().parse(template))
    except ValueError as exc:  # a lone { or }
        raise ValueError(f"{kind.value}: {exc} in {template!r} (write {{{{ }}}} for braces)")
    try:
        check_literal("".join(literal for literal, _, _, _ in parsed))
    except ValueError as exc:
        raise ValueError(f"{kind.value}: {template!r} {exc}") from None
    for _, name, spec, conversion in parsed:
        if name is None:
            continue
        if name not in allowed:
            raise ValueError(f"{kind.value}: unknown placeholder {{{name}}} in {template!r}; "
                             f"valid: {', '.join(allowed)}")
        if conversion or "{" in spec:
            raise ValueError(f"{kind.value}: {{{name}}}: only a plain format spec is allowed")
        try:
            check_spec(name, spec)  # no fill, type or width that renders a line break
            format(allowed[name], spec)
        except ValueError as exc:
            raise ValueError(f"{kind.value}: {exc}" if str(exc).startswith("{")
                             else f"{kind.value}: {{{name}:{spec}}}: {exc}") from None


def placeholders(template: str) -> set[str]:
    """The field names ``template`` uses (it has passed :func:`check_template`)."""
    return {name for _, name, _, _ in string.Formatter().parse(template) if name is not None}


def script_commands(script: str) -> list[str]:
    """The command of each line, split as Klipper's gcode.py splits it."""
    out = []
    for line in script.splitlines():
        line = line.split(";", 1)[0].strip().upper()
        if line:
            out.append("".join(re.split(r"([A-Z_]+|[A-Z*])", line)[:3]).strip())
    return out
