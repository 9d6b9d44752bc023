"""Which printer axis (and sign) each stage axis is: ``{x: X, y: -Y, z: Z}``."""

from __future__ import annotations

from typing import Mapping, Sequence

IDENTITY = {"x": "X", "y": "Y", "z": "Z"}


def check_axes_map(mapping: Mapping[str, str]) -> dict[str, str]:
    """Raise ValueError unless ``mapping`` sends x, y and z each to a different one of X, Y, Z,
    optionally negated (``-Y``)."""
    if set(mapping) != {"x", "y", "z"}:
        raise ValueError(f"needs exactly the keys x, y, z; got {sorted(mapping)}")
    letters = []
    for axis, target in mapping.items():
        text = str(target).strip().upper()
        if text.lstrip("-") not in ("X", "Y", "Z") or text.count("-") > 1:
            raise ValueError(f"{axis}: {target!r} is not a printer axis; use X, Y, Z or -X, -Y, "
                             "-Z")
        letters.append(text.lstrip("-"))
    if len(set(letters)) != 3:
        raise ValueError(f"two stage axes map to one printer axis: {dict(mapping)}")
    return {axis: str(target).strip().upper() for axis, target in mapping.items()}


class AxisMap:
    def __init__(self, mapping: Mapping[str, str]) -> None:
        self._to = {axis: (t.lstrip("-"), -1.0 if t.startswith("-") else 1.0)
                    for axis, t in check_axes_map(mapping).items()}

    def to_printer(self, values: Sequence[float]) -> dict[str, float]:
        """Stage (x, y, z) → ``{"X": …, "Y": …, "Z": …}`` in the printer's axes, same unit."""
        out = {letter: sign * float(v)
               for (letter, sign), v in zip((self._to[a] for a in "xyz"), values)}
        return {letter: out[letter] for letter in "XYZ"}

    def to_stage(self, values: Mapping[str, float]) -> tuple[float, float, float]:
        """Printer ``{"X": …}`` → stage (x, y, z), same unit."""
        return tuple(sign * values[letter] for letter, sign in (self._to[a] for a in "xyz"))
