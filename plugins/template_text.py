"""What a G-code template may hold, for the gcode and moonraker targets alike.

A template's placeholders are numbers, but a format spec decides what a number renders as: a
fill character can be a newline (``{cycle:\\n>12}`` sends two commands), ``c`` renders it as
the character of that code (cycle 10 is a newline), ``n`` inserts the locale's separators (not
always ASCII), and a width of 10⁹ allocates a gigabyte. So each spec is parsed, and refused
unless every value it can render is one short run of printable ASCII. The literal text may
break lines only with ``\\n`` (each line one command); no other control character.
"""

from __future__ import annotations

import re

# Python's format-spec mini-language: [[fill]align][sign][z][#][0][width][grouping][.precision]
# [type]; DOTALL so that a newline fill is seen as one.
SPEC = re.compile(r"(?:(?P<fill>.)?(?P<align>[<>=^]))?[-+ ]?z?#?0?(?P<width>\d*)[_,]?"
                  r"(?:\.(?P<precision>\d+))?(?P<type>.?)", re.DOTALL)
MAX_WIDTH = 40  # widest field, characters
MAX_PRECISION = 12  # most decimals (a float has about 16 significant digits)
TYPES = "bdeEfFgGoxX%"  # c renders a character, n the locale's separators, s is no number
NOT_FILL = ";#*"  # a comment (G-code, Klipper) or the checksum's start


def check_spec(name: str, spec: str) -> None:
    """Raise ValueError unless ``{name:spec}`` renders any number as printable ASCII."""
    field = f"{{{name}:{spec}}}" if spec.isprintable() else f"{{{name}}} with spec {spec!r}"
    match = SPEC.fullmatch(spec)
    if match is None:
        raise ValueError(f"{field}: not a format spec for a number")
    fill, kind = match["fill"], match["type"]
    if fill is not None and (not " " <= fill <= "~" or fill in NOT_FILL):
        raise ValueError(f"{field}: fill character {fill!r} is not allowed (a field renders "
                         f"as printable ASCII on one line, without {' '.join(NOT_FILL)})")
    if kind and kind not in TYPES:
        raise ValueError(f"{field}: type {kind!r} is not allowed (c renders a character, n the "
                         f"locale's separators); use one of {TYPES}")
    if match["width"] and int(match["width"]) > MAX_WIDTH:
        raise ValueError(f"{field}: width {int(match['width'])} is over {MAX_WIDTH}")
    if match["precision"] and int(match["precision"]) > MAX_PRECISION:
        raise ValueError(f"{field}: precision {int(match['precision'])} is over "
                         f"{MAX_PRECISION}")


def check_literal(text: str) -> None:
    """Raise ValueError if a template's literal text holds a control character other than
    ``\\n`` (``\\r``, ``\\v``, ``\\x1c``… also break lines, or reach the printer as bytes)."""
    bad = sorted({c for c in text if c != "\n" and not c.isprintable()})
    if bad:
        raise ValueError(f"holds {''.join(bad)!r}: only printable text, lines broken by a "
                         "newline")
