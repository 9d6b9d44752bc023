"""What a simulated head's frame costs: the sim camera's ``grab()`` with 1, 8 and 32 nozzles
fired, beside the one-nozzle rig's, and the split of a 32-droplet frame between building the
scene (flight, optics, disks) and rendering it (rasterising, blur, noise). A measurement, not
a target: ``python benchmarks/sim_head_grab.py`` (best of 5 rounds, ms per frame).

Two heads: configs/sim-head.yaml's (neighbours 40 px apart: 6 of a row in a view, the others'
droplets outside it), and a dense row of 64 at 28 µm (about 8 px apart) that puts all 32 fired
droplets inside both views, the renderer's worst case.
"""

from __future__ import annotations

import time
from pathlib import Path

from dropwatch import RigContext
from dropwatch.api import HeadLayout, NozzleRow
from dropwatch.config import load_config
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.types import Polarity, ViewRect

ROOT = Path(__file__).resolve().parents[1]
VIEWS = (ViewRect("real", 0, 0, 320, 480), ViewRect("mirror", 320, 0, 320, 480))
DENSE = HeadLayout([NozzleRow("A", 64, 28.0, 45.0, (-400.0, -400.0, 0.0))])


def best_ms(fn, n: int = 20, rounds: int = 5) -> float:
    times = []
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t) / n * 1e3)
    return min(times)


def sim_rig(registry, head, strobe=None):
    context = RigContext(polarity=Polarity.DARK, views=VIEWS, config_dir=Path("."), seed=1,
                         head=head)
    built = []
    for role, settings in (("stage", {}), ("strobe", strobe or {}), ("camera", {})):
        reg = registry.get(role, "sim")
        built.append(reg.factory(reg.settings(**settings), context))
    return built


def grab_ms(strobe, camera, ids) -> float:
    strobe.set_timing(550.0, 2.0)
    if ids:
        strobe.select_nozzles(ids)

    def one():
        strobe.fire()
        camera.grab(1.0)

    return best_ms(one)


def main() -> None:
    registry = build_registry(make_plugin_manager())
    _, strobe, camera = sim_rig(registry, None)
    print(f"one-nozzle rig: {grab_ms(strobe, camera, None):.2f} ms")
    config = load_config(ROOT / "configs" / "sim-head.yaml", registry)
    planted = config.plugins["strobe"].settings.model_dump()
    spreads = {k: v for k, v in planted.items() if not k.endswith("_nozzles")}
    for name, head, first, settings in (("sim-head.yaml", config.core.head.layout(), 1, planted),
                                        ("dense row", DENSE, 17, spreads)):
        stage, strobe, camera = sim_rig(registry, head, settings)
        if name == "sim-head.yaml":
            stage.move_to(-249.43, -249.43, 0.0)  # field A1-6 (A7…A32's droplets outside)
        for count in (1, 8, 32):
            ids = [f"A{i}" for i in range(first, first + count)]
            print(f"{name}, {count:2d} fired: {grab_ms(strobe, camera, ids):.2f} ms")
        world = camera.world
        flash = world.jet()  # the 32 of the last selection
        world.next_flash()
        reference = world.stage.actual_um + world.head_offset_um
        contents, _ = camera._head_flash(reference, flash)
        scene = best_ms(lambda: camera._head_flash(reference, flash))
        render = best_ms(lambda: camera.renderer.render(contents, world.rng_noise))
        print(f"{name}, 32 fired: scene {scene:.2f} ms, render {render:.2f} ms")


if __name__ == "__main__":
    main()
