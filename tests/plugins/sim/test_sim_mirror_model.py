"""The simulator's mirror view is exactly what the mirror-constrained calibration model assumes."""

import numpy as np
import pytest

from dropwatch.geometry import mirror_model


def angle_rad(a, b):
    """The angle between two lines (either sign of direction), from atan2 of the cross and dot
    products: well conditioned near 0, where arccos of a dot near 1 loses half the digits."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), abs(a @ b)))


def test_the_simulator_mirror_view_is_p_times_the_reflection():
    # The simulator builds its mirror view as a reflected camera (optics.reflect_camera), not
    # as P·M: agreement means the mirror model describes the simulated rig exactly, including
    # the misalignments an operator leaves.
    from dropwatch_plugins.sim.optics import design_rig

    rig = design_rig(width_px=640, height_px=480, um_per_px=2.5, working_distance_um=50_000.0,
                     aperture_um=1900.0, aim_um=(0, 0, -550), real_target_px=(159.5, 239.5),
                     mirror_target_px=(479.5, 239.5), mirror_yaw_error_deg=0.7,
                     mirror_tilt_deg=0.4, camera_roll_deg=0.3)
    views = rig.projection_matrices()
    M = mirror_model.reflection_matrix(rig.mirror.normal, rig.mirror.offset_um)
    assert np.allclose(views["real"] @ M, views["mirror"], rtol=0,
                       atol=1e-12 * np.abs(views["mirror"]).max())
    n, d = mirror_model.mirror_plane_from_pair(views["real"], views["mirror"])
    assert angle_rad(n, rig.mirror.normal) < 1e-9
    assert abs(d) == pytest.approx(abs(rig.mirror.offset_um), abs=1e-6)
    assert n @ rig.real.C > d  # our sign convention: the camera on the positive side
