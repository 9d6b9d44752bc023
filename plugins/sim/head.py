"""The simulated print head: each nozzle's own jetting physics, the firing pattern, the planted
dead, weak and misdirected nozzles and the crosstalk between fired neighbours.

Each nozzle's spread (speed, trajectory angle, volume) is drawn once from the head's own
random stream of the seed, four normal draws per nozzle in layout order whatever the settings,
so a nozzle keeps its character when a spread or a fault changes, and the single-nozzle rig's
streams are never touched. A nozzle's flight is the strobe's :class:`FlightModel` with its
traits applied, so the drive voltage (sweeps, corrections, an uncommanded step) acts on every
nozzle as it acts on the one nozzle of a plain rig.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from dropwatch.api import HeadLayout

from .flight import FlightModel, sphere_volume_pl

STATES = ("ok", "dead", "weak", "misdirected")


@dataclass(frozen=True)
class NozzleTraits:
    """What sets one nozzle apart from the strobe's nominal nozzle."""

    speed_offset_m_s: float  # its spread, added to the nominal speed before the weak factor
    tilt_x_deg: float  # spread + misdirection, added to the strobe's tilt
    tilt_y_deg: float
    volume_factor: float  # (1 + spread) × weak factor
    speed_factor: float  # the weak factor (1 for a healthy nozzle)
    state: str


def nozzle_traits(layout: HeadLayout, *, speed_spread_m_s: float, angle_spread_deg: float,
                  volume_spread: float, dead: Iterable[str] = (),
                  weak: Mapping[str, float] | None = None,
                  misdirected: Mapping[str, Sequence[float]] | None = None,
                  rng: np.random.Generator) -> tuple[NozzleTraits, ...]:
    """One :class:`NozzleTraits` per nozzle of ``layout``. ValueError names a fault's id that
    the head does not have."""
    weak, misdirected, dead = dict(weak or {}), dict(misdirected or {}), set(dead)
    for key, ids in (("dead_nozzles", dead), ("weak_nozzles", weak),
                     ("misdirected_nozzles", misdirected)):
        unknown = sorted(i for i in ids if i not in layout)
        if unknown:
            raise ValueError(f"{key}: {_unknown(layout, unknown[0])}")
    z = rng.standard_normal((len(layout), 4))  # speed, angle x, angle y, volume
    traits = []
    for n, (zs, zx, zy, zv) in zip(layout.nozzles, z):
        factor = float(weak.get(n.id, 1.0))
        extra_x, extra_y = misdirected.get(n.id, (0.0, 0.0))
        state = ("dead" if n.id in dead else "weak" if n.id in weak
                 else "misdirected" if n.id in misdirected else "ok")
        traits.append(NozzleTraits(
            speed_offset_m_s=float(zs) * speed_spread_m_s,
            tilt_x_deg=float(zx) * angle_spread_deg + float(extra_x),
            tilt_y_deg=float(zy) * angle_spread_deg + float(extra_y),
            # A spread of a few % cannot reach 0; the floor only guards a silly setting.
            volume_factor=max(0.05, 1.0 + float(zv) * volume_spread) * factor,
            speed_factor=factor, state=state))
    return tuple(traits)


def _unknown(layout: HeadLayout, nozzle_id: str) -> str:
    rows = ", ".join(f"{r.name}1…{r.name}{r.count}" for r in layout.rows)
    return f"no nozzle {nozzle_id!r} in the head (rows {rows})"


class SimHead:
    """The head's nozzles as the strobe jets them: the traits, the firing pattern, and each
    fired nozzle's flight model."""

    def __init__(self, layout: HeadLayout, traits: Sequence[NozzleTraits],
                 crosstalk_speed_m_s: float = 0.0) -> None:
        self.layout = layout
        self.traits = tuple(traits)
        self.crosstalk_speed_m_s = float(crosstalk_speed_m_s)
        nozzles = layout.nozzles
        # Immediate neighbours: the same row, number ± 1 (the layout lists rows in order).
        self._neighbours = tuple(
            tuple(j for j in (i - 1, i + 1)
                  if 0 <= j < len(nozzles) and nozzles[j].row == nozzles[i].row)
            for i in range(len(nozzles)))
        self.pattern: tuple[int, ...] = (0,)  # before any selection: the first nozzle
        self._base: FlightModel | None = None
        self._models: dict[tuple[int, int], FlightModel] = {}

    def select(self, ids: Iterable[str]) -> tuple[int, ...]:
        """The firing pattern from the next jet on; ValueError names an unknown id."""
        if isinstance(ids, str):
            ids = [ids]
        ids = list(ids)
        if not ids:
            raise ValueError("sim strobe: select_nozzles needs at least one nozzle id")
        unknown = [i for i in ids if i not in self.layout]
        if unknown:
            raise ValueError(f"sim strobe: {_unknown(self.layout, unknown[0])}")
        self.pattern = tuple(dict.fromkeys(self.layout.index(i) for i in ids))
        return self.pattern

    def fired_neighbours(self, index: int, fired: Sequence[int]) -> int:
        return sum(1 for j in self._neighbours[index] if j in fired)

    def flight_for(self, base: FlightModel, index: int, fired: Sequence[int] = ()
                   ) -> FlightModel:
        """Nozzle ``index``'s flight when the nozzles ``fired`` jet together (its crosstalk
        from them); without ``fired``, alone."""
        if base is not self._base:  # a new drive voltage or model: rebuild on demand
            self._base, self._models = base, {}
        k = self.fired_neighbours(index, fired)
        key = (index, k)
        model = self._models.get(key)
        if model is None:
            model = self._models[key] = self._apply(base, self.traits[index], k)
        return model

    def _apply(self, base: FlightModel, t: NozzleTraits, fired_neighbours: int) -> FlightModel:
        w = t.speed_factor
        volume = (sphere_volume_pl(base.droplet_diameter_um) if base.droplet_volume_pl is None
                  else base.droplet_volume_pl)
        return dataclasses.replace(
            base,
            speed_at_ref_m_s=w * (base.speed_at_ref_m_s + t.speed_offset_m_s),
            speed_per_volt_m_s=w * base.speed_per_volt_m_s,
            tilt_x_deg=base.tilt_x_deg + t.tilt_x_deg,
            tilt_y_deg=base.tilt_y_deg + t.tilt_y_deg,
            droplet_volume_pl=volume * t.volume_factor,
            volume_per_volt_pl=base.volume_per_volt_pl * t.volume_factor,
            crosstalk_fall_m_s=base.crosstalk_fall_m_s
            + self.crosstalk_speed_m_s * fired_neighbours,
            clog_at_droplet=1 if t.state == "dead" else base.clog_at_droplet)

    def nozzle_truth(self, base: FlightModel, droplet_number: int | None = None) -> dict:
        """id → {state, speed_m_s, angle_x_deg, angle_y_deg, volume_pl}: each nozzle jetting
        alone (no crosstalk) at ``base``'s drive for droplet ``droplet_number`` (its
        uncommanded step included once due). A dead nozzle has no speed or angles (None) and
        volume 0. Angles are from vertical, atan(v_x / |v_z|), as ProcessSample's."""
        out = {}
        for i, n in enumerate(self.layout.nozzles):
            t = self.traits[i]
            if t.state == "dead":
                out[n.id] = {"state": t.state, "speed_m_s": None, "angle_x_deg": None,
                             "angle_y_deg": None, "volume_pl": 0.0}
                continue
            model = self.flight_for(base, i)
            fall = model.fall_speed_m_s(droplet_number)
            vx, vy, vz = model.velocity_m_s(fall)
            out[n.id] = {"state": t.state, "speed_m_s": float(math.sqrt(vx * vx + vy * vy
                                                                          + vz * vz)),
                         "angle_x_deg": math.degrees(math.atan(vx / abs(vz))),
                         "angle_y_deg": math.degrees(math.atan(vy / abs(vz))),
                         "volume_pl": float(model.volume_at_pl(droplet_number))}
        return out
