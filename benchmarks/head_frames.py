"""Frames of a head's droplets, many at once, rendered through the sim camera's renderer.

The simulated camera (``plugins/sim``) draws one nozzle's droplet per flash; this draws any
number: each fired nozzle's capillary at its position and its droplet (a round disk, blurred by
its own defocus) where the caller puts it, with the exact image centres as the truth. The
calibration is the one the sim rig's procedure would make, from a grid of targets imaged
exactly through the camera's optics. Shared by the many-droplet benchmark and its tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dropwatch.api import Polarity, RigContext, ViewRect
from dropwatch.geometry.calibration import Calibration, fit_calibration
from dropwatch.nozzles import HeadLayout, NozzleRow
from dropwatch_plugins.sim.render import Capillary, Disk, ViewContent

AIM_UM = (0.0, 0.0, -550.0)  # the sim camera's default aim: 550 µm below the reference
NOZZLE_AXIS_PROBE_UM = 1000.0


@dataclass(frozen=True)
class Shot:
    """One rendered frame: the image and, per droplet drawn, its position and exact centres."""

    image: np.ndarray
    droplets_um: np.ndarray  # (K, 3)
    centres_px: dict[str, np.ndarray]  # view -> (K, 2)
    diameter_px: dict[str, np.ndarray]  # view -> (K,)


class HeadCamera:
    """A sim camera of ``width_px`` × ``height_px`` (real view left, mirror view right) aimed
    at ``aim_um`` and its exact calibration over a cube of ``span_um`` about the aim."""

    def __init__(self, registry, *, width_px: int = 640, height_px: int = 480,
                 polarity: Polarity = Polarity.DARK, seed: int = 1, span_um: float = 800.0,
                 aim_um=AIM_UM, **camera) -> None:
        half = width_px // 2
        self.views = (ViewRect("real", 0, 0, half, height_px),
                      ViewRect("mirror", half, 0, width_px - half, height_px))
        self.context = RigContext(polarity=polarity, views=self.views, config_dir=Path("."),
                                  seed=seed)
        reg = registry.get("camera", "sim")
        self.camera = reg.factory(reg.settings(width_px=width_px, height_px=height_px,
                                               aim_um=tuple(aim_um), **camera), self.context)
        self.rig = self.camera.rig
        self.polarity = polarity
        g = np.linspace(-span_um / 2, span_um / 2, 5)
        world = np.array([(aim_um[0] + x, aim_um[1] + y, aim_um[2] + z)
                          for x in g for y in g for z in g])
        self.calibration: Calibration = fit_calibration(
            world, self.rig.image_px("real", world), self.rig.image_px("mirror", world),
            **({"model": "refined", "radial_terms": 1} if self.rig.distortion else {}))
        self.pair = self.calibration.pair()

    def scene(self, nozzles_um, droplets_um, *, diameter_um: float = 60.0,
              nozzle_od_um: float = 60.0, satellites_um=None,
              satellite_diameter_um: float = 15.0) -> list[ViewContent]:
        """The view contents: a capillary at every nozzle (K×3 µm), a droplet at every row
        of ``droplets_um`` (its own count; NaN rows are not drawn) and the satellites."""
        rig = self.rig
        out = []
        for view in ("real", "mirror"):
            caps = []
            for tip in np.asarray(nozzles_um, float).reshape(-1, 3):
                a = rig.image_px(view, tip)
                b = rig.image_px(view, tip + (0.0, 0.0, NOZZLE_AXIS_PROBE_UM))
                axis = (b - a) / np.linalg.norm(b - a)
                caps.append(Capillary(float(a[0]), float(a[1]), (float(axis[0]), float(axis[1])),
                                      nozzle_od_um * rig.scale_px_per_um(view, tip),
                                      2.0 * math.tan(math.radians(5.0)),
                                      rig.blur_sigma_px(view, tip)))
            drops = np.asarray(droplets_um, float).reshape(-1, 3)
            disks = [self._disk(view, p, diameter_um) for p in drops if np.isfinite(p).all()]
            disks += [self._disk(view, p, satellite_diameter_um)
                      for p in np.asarray(satellites_um if satellites_um is not None else
                                          np.empty((0, 3)), float).reshape(-1, 3)]
            out.append(ViewContent(view, tuple(disks), tuple(caps)))
        return out

    def _disk(self, view: str, point, diameter_um: float) -> Disk:
        uv = self.rig.image_px(view, point)
        return Disk(float(uv[0]), float(uv[1]),
                    0.5 * diameter_um * self.rig.scale_px_per_um(view, point),
                    self.rig.blur_sigma_px(view, point))

    def shoot(self, nozzles_um, droplets_um, rng: np.random.Generator, **scene) -> Shot:
        """Render the scene with the camera's noise; the truth of every drawn droplet."""
        drops = np.asarray(droplets_um, float).reshape(-1, 3)
        drops = drops[np.isfinite(drops).all(axis=1)]
        image = self.camera.renderer.render(self.scene(nozzles_um, drops, **scene), rng)
        centres = {v: self.rig.image_px(v, drops).reshape(-1, 2) for v in ("real", "mirror")}
        diameters = {v: np.array([2 * self._disk(v, p, scene.get("diameter_um", 60.0)).radius_px
                                  for p in drops]) for v in ("real", "mirror")}
        return Shot(image, drops, centres, diameters)


def diagonal_head(rows: int, per_row: int, pitch_um: float, *, direction_deg: float = 45.0,
                  row_step_um=(0.0, 0.0, 0.0)) -> HeadLayout:
    """``rows`` parallel rows of ``per_row`` nozzles at ``direction_deg``, each row ``row_step_um``
    from the one before, the whole centred on the reference in XY."""
    d = math.radians(direction_deg)
    along = np.array([math.cos(d), math.sin(d), 0.0]) * pitch_um * (per_row - 1)
    step = np.asarray(row_step_um, float)
    centre = 0.5 * along + 0.5 * (rows - 1) * step
    names = [chr(ord("A") + r) for r in range(rows)]
    return HeadLayout([NozzleRow(n, per_row, pitch_um, direction_deg,
                                 tuple(float(c) for c in (r * step - centre * (1, 1, 0))))
                       for r, n in enumerate(names)])
