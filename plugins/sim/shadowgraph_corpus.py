"""The corpus of real-looking frames every detector is held to (:mod:`.shadowgraph` renders them).

Each :class:`Case` is a frame, the view(s) to search and what a detector must say: ``ok`` at the
main droplet (within :data:`CENTRE_TOLERANCE_PX`), or, where the main droplet cannot be measured
(cut by the view's border, still joined to the nozzle, absent), one of the statuses that say so
and never ``ok``. The cases follow what was seen on a public set of real inkjet shadowgraphs
(2048×1536 JPEG: the nozzle plate at one side, droplets 100–136 px with a saturated lensing spot,
ligaments, satellites, strong vignetting), and span droplets of 20–140 px.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from dropwatch.api import Polarity, RigContext, ViewRect

from .shadowgraph import Satellite, Shadowgraph, ShadowgraphTruth, render_shadowgraph

CENTRE_TOLERANCE_PX = 0.5  # of the main droplet's true centre, for an ``ok``
# ... for a detector whose centre is a cell of its accumulator (``hough`` at dp 1: half a pixel
# on each axis)
GRID_TOLERANCE_PX = 0.75


def tolerance_px(detector: str) -> float:
    """How near the main droplet's true centre a detector's ``ok`` must be."""
    return GRID_TOLERANCE_PX if detector == "hough" else CENTRE_TOLERANCE_PX


@dataclass(frozen=True)
class Case:
    name: str
    scene: Shadowgraph
    view: tuple[int, int, int, int] | None = None  # x, y, w, h; None: the whole frame
    expect_ok: bool = True  # False: the main droplet cannot be measured; any status but ok
    note: str = ""
    um_per_px: float = 1.0  # the optics' scale the frame was taken at: 60 px are 60 µm

    def context(self) -> RigContext:
        """What a detector's factory gets for this frame: its views and the optics' scale."""
        return RigContext(polarity=Polarity.DARK, views=self.views(), config_dir=Path("."),
                          um_per_px=self.um_per_px)

    def views(self) -> tuple[ViewRect, ...]:
        x, y, w, h = self.view or (0, 0, self.scene.width_px, self.scene.height_px)
        return (ViewRect("real", x, y, w, h),)

    def render(self, seed: int = 0) -> tuple[np.ndarray, ShadowgraphTruth]:
        return render_shadowgraph(self.scene, seed)


BASE = Shadowgraph()
# The real set's look: 2048×1536, plate at the top, droplet ~120 px, saturated spot, ligament,
# satellites, vignetting to black at the corner furthest from its centre, JPEG.
REAL = Shadowgraph(width_px=2048, height_px=1536, u_px=1010.3, v_px=720.6, diameter_px=122.0,
                   plate_px=180.0, meniscus_px=40.0, ligament_px=260.0, ligament_width_px=16.0,
                   satellites=(Satellite(380.0, 30.0), Satellite(470.0, 18.0, 4.0)),
                   vignetting=1.15, vignetting_centre=(0.42, 0.45), blur_sigma_px=1.8,
                   jpeg_quality=85, colour=False)

CASES: tuple[Case, ...] = (
    Case("small 20 px", replace(BASE, diameter_px=20.0, u_px=300.4, v_px=240.7), um_per_px=2.0),
    Case("40 px, mild vignetting", replace(BASE, diameter_px=40.0, u_px=333.2, v_px=250.1)),
    Case("140 px", replace(BASE, diameter_px=140.0, u_px=322.6, v_px=251.3), um_per_px=0.5),
    Case("no lensing spot", replace(BASE, spot_fraction=0.0, u_px=310.5, v_px=230.25)),
    Case("large saturated spot", replace(BASE, diameter_px=100.0, spot_fraction=0.38,
                                         spot_gain=2.5, u_px=318.7, v_px=262.9), um_per_px=0.6),
    Case("nozzle plate and meniscus in view",
         replace(BASE, plate_px=90.0, meniscus_px=25.0, u_px=318.3, v_px=300.8)),
    Case("ligament to the meniscus",
         replace(BASE, plate_px=70.0, meniscus_px=20.0, ligament_px=130.0, ligament_width_px=8.0,
                 u_px=320.6, v_px=330.2, diameter_px=56.0),
         note="the droplet still hangs on its ligament; its head is round and measurable"),
    Case("free ligament behind the droplet",
         replace(BASE, ligament_px=90.0, ligament_width_px=10.0, u_px=300.1, v_px=320.4)),
    Case("satellites of several sizes and distances",
         replace(BASE, u_px=330.3, v_px=330.6, diameter_px=50.0,
                 satellites=(Satellite(90.0, 22.0), Satellite(150.0, 12.0, 4.0),
                             Satellite(200.0, 8.0, -3.0)))),
    Case("touching satellite",
         replace(BASE, u_px=320.2, v_px=300.5, diameter_px=60.0,
                 satellites=(Satellite(40.0, 22.0),))),
    Case("satellite as large as half the droplet",
         replace(BASE, u_px=320.8, v_px=320.1, diameter_px=60.0,
                 satellites=(Satellite(100.0, 40.0),))),
    Case("vignetting to black at a corner",
         replace(BASE, vignetting=1.3, vignetting_centre=(0.35, 0.35), u_px=260.4, v_px=220.3)),
    Case("corner falls to black, no nozzle in the view",
         replace(BASE, vignetting=1.2, vignetting_centre=(0.3, 0.4), plate_px=60.0,
                 u_px=250.5, v_px=260.2), view=(0, 80, 640, 400)),
    Case("defocused", replace(BASE, blur_sigma_px=4.0, u_px=320.9, v_px=240.4)),
    Case("JPEG quality 60", replace(BASE, jpeg_quality=60, u_px=301.3, v_px=249.6)),
    Case("12-bit sensor", replace(BASE, bit_depth=12, u_px=322.2, v_px=244.8)),
    Case("16-bit sensor", replace(BASE, bit_depth=16, u_px=318.1, v_px=251.9)),
    Case("dim backlight", replace(BASE, backlight_grey=70.0, u_px=321.4, v_px=239.7)),
    Case("real-like 2048×1536", REAL, um_per_px=0.45),
    Case("real-like 2048×1536, nozzle out of the view", REAL, view=(0, 300, 2048, 1236),
         um_per_px=0.45),
    # What must not be ok: the main droplet cut by the view's border, still on the nozzle, absent.
    Case("droplet cut by the view's border", replace(BASE, u_px=620.0, v_px=240.0),
         expect_ok=False),
    Case("droplet still on the nozzle",
         replace(BASE, plate_px=120.0, meniscus_px=10.0, u_px=320.0, v_px=140.0),
         expect_ok=False),
    Case("no droplet, satellites only",
         replace(BASE, diameter_px=0.0, spot_fraction=0.0,
                 satellites=(Satellite(0.0, 9.0), Satellite(80.0, 7.0))), expect_ok=False),
)
