"""Which nozzle each located droplet came from: traced back to the nozzle plate.

A droplet flies from its nozzle along the vertical (or along its velocity, when known); the
point where that line meets the plate (the nozzles' z) lies within a misdirection's reach of
its nozzle, and about a pitch from the next. :func:`attribute` gives each droplet the nearest
nozzle within ``radius_um`` there, and reports — never resolves — two droplets that claim one
nozzle and a droplet that reaches none. Pure: positions in, indices out. (The per-frame
:func:`dropwatch.monitor.locate_many.locate_all` reads the same nearest nozzle from the
correspondence's compiled pass, which traces every pair it makes the same way.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dropwatch.geometry.correspondence import nearest_nozzles, trace_to_plate

# The default reach of a nozzle, as a fraction of the head's pitch: a wrong pairing of a 45°
# row traces half a pitch off the row, and a misdirection of 1.5° over 550 µm of flight is
# 0.1 pitch of 141 µm.
RADIUS_PITCH_FRACTION = 0.4


@dataclass(frozen=True)
class Attribution:
    """Per droplet the nozzle (index into the nozzles given; -1: none within the radius) and
    its distance at the plate (µm; beyond the radius: at least the radius, inf when no nozzle
    is within it in x); the nozzles claimed by more than one
    droplet (nozzle index, droplet indices) and the droplets that reach no nozzle."""

    nozzle: np.ndarray  # (P,) int
    distance_um: np.ndarray  # (P,)
    conflicts: tuple[tuple[int, tuple[int, ...]], ...]
    unreached: tuple[int, ...]

    def claimed_once(self, k: int) -> int | None:
        """The one droplet attributed to nozzle ``k``, or None (none, or in conflict)."""
        hits = np.flatnonzero(self.nozzle == k)
        return int(hits[0]) if len(hits) == 1 else None


def attribute(positions_um, nozzles_um, *, radius_um: float, direction=None) -> Attribution:
    """Attribute droplets (P×3 µm) to nozzles (K×3 µm, the plate at their mean z) by tracing
    each back along the vertical (``direction`` None) or ``direction``."""
    if not radius_um > 0:
        raise ValueError(f"the attribution radius must be > 0 µm, got {radius_um!r}")
    pos = np.asarray(positions_um, float).reshape(-1, 3)
    noz = np.asarray(nozzles_um, float).reshape(-1, 3)
    if len(pos) == 0 or len(noz) == 0:
        return Attribution(np.full(len(pos), -1, np.int64), np.full(len(pos), np.inf), (),
                           tuple(range(len(pos))))
    at = np.ascontiguousarray(trace_to_plate(pos, float(noz[:, 2].mean()), direction))
    nozzle = np.empty(len(pos), np.int64)
    dist = np.empty(len(pos))
    nearest_nozzles(at, np.ascontiguousarray(noz[:, :2]), float(radius_um), nozzle, dist)
    _, several = claims(nozzle.tolist(), len(noz))
    conflicts = tuple((k, tuple(ps)) for k, ps in sorted(several.items()))
    return Attribution(nozzle, dist, conflicts, tuple(int(i) for i in np.flatnonzero(nozzle < 0)))


def claims(nozzle_of: list[int], n_nozzles: int) -> tuple[list[int], dict[int, list[int]]]:
    """Who claims each nozzle, from each droplet's nozzle index (-1: none): per nozzle the one
    droplet attributed to it (-1: none, or several), and the nozzles several droplets claim,
    with those droplets in order. Plain lists: the per-frame matcher calls it on every frame."""
    owner = [-1] * n_nozzles
    several: dict[int, list[int]] = {}
    for p, k in enumerate(nozzle_of):
        if k < 0:
            continue
        if k in several:
            several[k].append(p)
        elif owner[k] >= 0:
            several[k] = [owner[k], p]
            owner[k] = -1
        else:
            owner[k] = p
    return owner, several
