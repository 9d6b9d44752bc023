"""locate_all on the simulated head of configs/sim-head.yaml, as a survey fires it: each field's
firing pattern jets several nozzles at once, the ``fast`` detector's detect_all finds them, the
calibration pairs and attributes them, and the planted faults come out as they were planted
(A9 dead: missing; A22 misdirected 1.5°: still its own droplet), every position against
``Frame.truth["nozzles"]``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dropwatch.config import load_config
from dropwatch.geometry.calibration import fit_calibration
from dropwatch.head.fields import field_of, plan_fields
from dropwatch.monitor.locate_many import detect_all_views, locate_all
from dropwatch.monitor.rig import build_rig
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.types import DropletStatus, TruthKey

ROOT = Path(__file__).resolve().parents[3]
POSITION_UM = 0.5  # the single droplet's accuracy on the sim rig is a few tenths of a µm


@pytest.fixture(scope="module")
def head_rig():
    """The rig of configs/sim-head.yaml, its calibration made exactly from the sim camera's
    optics (lens included: a 1-term radial model), and the head's fields of view."""
    registry = build_registry(make_plugin_manager())
    config = load_config(str(ROOT / "configs" / "sim-head.yaml"), registry)
    rig = build_rig(config, registry)
    optics = rig.camera.rig
    g = np.linspace(-300.0, 300.0, 5)
    world = np.array([(x, y, -550.0 + z) for x in g for y in g for z in g])
    cal = fit_calibration(world, optics.image_px("real", world), optics.image_px("mirror", world),
                          model="refined", radial_terms=1)
    head = config.core.head
    centre = head.field_centre_um or config.core.calibration.centre_um  # as the survey takes it
    fields = plan_fields(rig.context.head, span_um=head.field_span_um, centre_um=centre,
                         fire_every=head.fire_every)
    yield rig, cal.pair(), fields
    rig.close()


def fire(rig, pair, fields, ids):
    field = field_of(fields, ids)
    rig.stage.move_to(*field.reference_um)
    rig.strobe.set_timing(550.0, 1.0)
    rig.strobe.select_nozzles(ids)
    rig.strobe.fire()
    frame = rig.camera.grab(1.0)
    per_view = detect_all_views(rig.detector, frame.image, rig.views, rig.polarity)
    out = locate_all(per_view, pair, rig.context.head, rig.stage.position_um(), ids, cycle=0,
                     frame=frame)
    truth = {e["nozzle"]: e for e in frame.truth[TruthKey.NOZZLES]}
    return out, truth


@pytest.mark.parametrize("ids, dead", [(("A7", "A9", "A11"), {"A9"}),
                                       (("A20", "A22", "A24"), set())],
                         ids=["dead-A9", "misdirected-A22"])
def test_a_firing_pattern_of_the_sim_head_is_located_nozzle_by_nozzle(head_rig, ids, dead):
    """Every fired nozzle's droplet in fired order: ok at its true position, or missing for the
    dead one; no stray, no ambiguity."""
    rig, pair, fields = head_rig
    out, truth = fire(rig, pair, fields, ids)
    assert [d.nozzle for d in out.droplets] == list(ids)
    for d in out.droplets:
        if d.nozzle in dead:
            assert d.status is DropletStatus.MISSING
            continue
        assert d.status is DropletStatus.OK, (d.nozzle, d.status, out.ambiguities)
        err = np.linalg.norm(d.position_um - np.array(truth[d.nozzle][TruthKey.DROPLET_UM]))
        assert err < POSITION_UM, (d.nozzle, err)
    assert out.strays == () and out.ambiguities == ()
