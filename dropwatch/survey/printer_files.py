"""The bad-nozzle list in the forms printers take. Pure: text out.

**Nozzle mask file** (``nozzle-mask.txt``): ``#`` lines are comments; every other line is one
nozzle row, its name, one space, then one digit per nozzle of the row in order from nozzle 1:
``1`` print with it, ``0`` masked off (dead, weak or misdirected). ``A 1111011111`` masks A5
of a ten-nozzle row. A nozzle the survey could not judge (``unknown``) stays ``1``: a mask
removes only what was found bad.

**Klipper macro** (``dropwatch_nozzle_mask.cfg``, for ``[include dropwatch_nozzle_mask.cfg]``
in ``printer.cfg``): a ``[gcode_macro DROPWATCH_NOZZLE_MASK]`` section whose ``variable_``
options (lower-case names, values Python literals, as Klipper's gcode_macro takes them) hold
the mask per row (``mask``: row → digit string), the bad nozzles (``bad``: list of ids) and
their states (``states``: id → state); its ``gcode`` reports them with
``action_respond_info``. A print macro reads them as
``printer["gcode_macro DROPWATCH_NOZZLE_MASK"].mask``.

**G-code snippet** (``nozzle-mask.gcode``): for a controller that is not Klipper, the mask as
``;`` comment lines in the nozzle mask file's format (one per row) and an ``M117`` message
that shows how many nozzles are masked; a host that runs its own mask command fills it in from
the comment lines.
"""

from __future__ import annotations

from dropwatch.survey.head_health import BAD, HeadHealth

MASK_FILE = "nozzle-mask.txt"
KLIPPER_FILE = "dropwatch_nozzle_mask.cfg"
GCODE_FILE = "nozzle-mask.gcode"
MACRO = "DROPWATCH_NOZZLE_MASK"


def masks(layout, health: HeadHealth) -> dict[str, str]:
    """Row name → its mask digits (``1`` print, ``0`` masked)."""
    bad = {v.nozzle for v in health.verdicts if v.state in BAD}
    return {row.name: "".join("0" if n.id in bad else "1" for n in layout.in_row(row.name))
            for row in layout.rows}


def _bad(health: HeadHealth):
    return [(v.nozzle, v.state.value) for v in health.verdicts if v.state in BAD]


def mask_text(layout, health: HeadHealth, title: str) -> str:
    lines = [f"# {title}",
             "# dropwatch nozzle mask: one line per row: the row's name, then one digit per",
             "# nozzle from nozzle 1 (1: print with it, 0: masked off: dead, weak or",
             "# misdirected)"]
    lines += [f"{row} {digits}" for row, digits in masks(layout, health).items()]
    return "\n".join(lines) + "\n"


def klipper_macro(layout, health: HeadHealth, title: str) -> str:
    bad = _bad(health)
    mask = masks(layout, health)
    said = ", ".join(f"{n} {s}" for n, s in bad) or "none"
    # No '#' or ';' in a value: Klipper's config reader would take the rest as a comment.
    return "\n".join([
        f"# {title}",
        f"# Include from printer.cfg: [include {KLIPPER_FILE}]",
        f"# A print macro reads printer[\"gcode_macro {MACRO}\"].mask (row: digits, 1 print,",
        "# 0 masked), .bad (the masked ids) and .states (id: dead, weak or misdirected).",
        f"[gcode_macro {MACRO}]",
        f"description: dropwatch survey: {len(bad)} of {len(layout)} nozzles masked",
        f"variable_mask: {mask!r}",
        f"variable_bad: {[n for n, _ in bad]!r}",
        f"variable_states: {dict(bad)!r}",
        "gcode:",
        f"  {{action_respond_info(\"dropwatch nozzle mask: {len(bad)} of {len(layout)} "
        f"masked: {said}\")}}",
    ]) + "\n"


def gcode_snippet(layout, health: HeadHealth, title: str) -> str:
    bad = _bad(health)
    lines = [f"; {title}",
             "; dropwatch nozzle mask, one line per row: NOZZLE_MASK ROW=<row> MASK=<digits>",
             "; (one digit per nozzle from nozzle 1; 1: print with it, 0: masked off)"]
    lines += [f"; NOZZLE_MASK ROW={row} MASK={digits}"
              for row, digits in masks(layout, health).items()]
    lines += [f"; masked: {n} ({s})" for n, s in bad]
    lines.append(f"M117 dropwatch: {len(bad)} of {len(layout)} nozzles masked")
    return "\n".join(lines) + "\n"
