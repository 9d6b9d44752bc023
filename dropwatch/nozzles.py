"""The print head's nozzles: their ids, rows and positions relative to the head's reference.

A contract shared by the core, the config and the plugins (a simulated head jets from these
positions; a stage plugin moves the head by its reference). Pure: numbers and names only.

The head's **reference** is the point the stage positions: the calibration's "nozzle" of a
single-nozzle rig. Nozzle ``k`` (1-based) of a row sits at ``reference + row.offset_um +
(k − 1)·pitch_um·(cos d, sin d, 0)``, ``d`` the row's direction in the stage's XY plane from +X
toward +Y. Its id is the row's name and its number, ``A1`` … ``A128``: what a printer's nozzle
mask and a Klipper macro take.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

ROW_NAME = re.compile(r"^[A-Za-z][A-Za-z_]*$")  # letters only: "A12" is row A, nozzle 12
NOZZLE_ID = re.compile(r"^([A-Za-z][A-Za-z_]*)([1-9][0-9]*)$")


@dataclass(frozen=True)
class NozzleRow:
    """One straight row of equally spaced nozzles."""

    name: str
    count: int
    pitch_um: float
    direction_deg: float = 0.0
    offset_um: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not ROW_NAME.match(self.name):
            raise ValueError(f"row name {self.name!r} must be letters (and _), so that "
                             "name + number is one nozzle id")
        if self.count < 1:
            raise ValueError(f"row {self.name}: count must be ≥ 1, got {self.count}")
        if not (self.pitch_um > 0 and math.isfinite(self.pitch_um)):
            raise ValueError(f"row {self.name}: pitch_um must be > 0, got {self.pitch_um!r}")

    @property
    def direction(self) -> np.ndarray:
        d = math.radians(self.direction_deg)
        return np.array([math.cos(d), math.sin(d), 0.0])


@dataclass(frozen=True)
class Nozzle:
    """One nozzle: its id, row, 1-based number in the row, and offset from the reference, µm."""

    id: str
    row: str
    number: int
    offset_um: tuple[float, float, float]


class HeadLayout:
    """Every nozzle of a head, in row order; built once from the config's ``head`` section."""

    def __init__(self, rows: Sequence[NozzleRow]) -> None:
        if not rows:
            raise ValueError("a head needs at least one nozzle row")
        names = [r.name for r in rows]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ValueError(f"row name {twice[0]!r} is given to more than one row")
        self.rows = tuple(rows)
        nozzles = []
        for row in rows:
            base = np.asarray(row.offset_um, dtype=float)
            for k in range(row.count):
                p = base + k * row.pitch_um * row.direction
                nozzles.append(Nozzle(f"{row.name}{k + 1}", row.name, k + 1,
                                      (float(p[0]), float(p[1]), float(p[2]))))
        self.nozzles = tuple(nozzles)
        self._index = {n.id: i for i, n in enumerate(nozzles)}
        self.offsets_um = np.array([n.offset_um for n in nozzles], dtype=float)
        self.offsets_um.setflags(write=False)

    def __len__(self) -> int:
        return len(self.nozzles)

    def __contains__(self, nozzle_id: str) -> bool:
        return nozzle_id in self._index

    @property
    def ids(self) -> tuple[str, ...]:
        return tuple(n.id for n in self.nozzles)

    def index(self, nozzle_id: str) -> int:
        """The nozzle's position in :attr:`nozzles`; a one-line error names an unknown id."""
        try:
            return self._index[nozzle_id]
        except KeyError:
            raise KeyError(f"no nozzle {nozzle_id!r} in the head (rows "
                           f"{', '.join(f'{r.name}1…{r.name}{r.count}' for r in self.rows)})"
                           ) from None

    def nozzle(self, nozzle_id: str) -> Nozzle:
        return self.nozzles[self.index(nozzle_id)]

    def in_row(self, row: str) -> tuple[Nozzle, ...]:
        return tuple(n for n in self.nozzles if n.row == row)

    def positions_um(self, reference_um, ids: Iterable[str] | None = None) -> np.ndarray:
        """(N, 3) stage positions of the nozzles ``ids`` (all when None) with the head's
        reference at ``reference_um``."""
        ref = np.asarray(reference_um, dtype=float)
        if ids is None:
            return self.offsets_um + ref
        return self.offsets_um[[self.index(i) for i in ids]] + ref

    def pitch_um(self) -> float:
        """The smallest pitch of the head's rows: how far apart two nozzles can be."""
        return min(r.pitch_um for r in self.rows)


def parse_nozzle_id(nozzle_id: str) -> tuple[str, int]:
    """(row, number) of an id such as ``A12``; ValueError names an id that is not one."""
    m = NOZZLE_ID.match(nozzle_id)
    if not m:
        raise ValueError(f"{nozzle_id!r} is not a nozzle id (a row's letters and a number "
                         "from 1, e.g. A12)")
    return m.group(1), int(m.group(2))
