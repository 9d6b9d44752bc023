"""The survey sizer's window (dropwatch.survey.procedure.window_px): never wide enough to hold a
neighbouring droplet of the same pattern in either view, never wider than the sizer's own, and
not below what a silhouette needs."""

import numpy as np

from dropwatch.sizing.fitted_size import WINDOW_PX
from dropwatch.survey.procedure import MIN_WINDOW_PX, window_px
from dropwatch.types import ViewRect


class LinearViews:
    """The simulated rig's geometry in the small: the real view's u follows +X, the mirror
    view's −Y, v follows −Z in both, 0.4 px/µm."""

    def project(self, view, X):
        x, y, z = np.asarray(X, float)
        return np.array([0.4 * x, -0.4 * z]) if view == "real" else np.array([-0.4 * y,
                                                                                -0.4 * z])


VIEWS = (ViewRect("real", 0, 0, 320, 480), ViewRect("mirror", 320, 0, 320, 480))


def row(pitch_um, direction_deg, n=3):
    d = np.radians(direction_deg)
    return np.array([[k * pitch_um * np.cos(d), k * pitch_um * np.sin(d), 0.0] for k in range(n)])


def test_the_window_is_the_closest_spacing_in_either_view():
    # every other nozzle of a 141.1 µm row along 45°: 200 µm apart in X and in Y, 80 px each
    w = window_px(LinearViews(), VIEWS, row(2 * 141.1, 45))
    assert w == int(0.4 * 2 * 141.1 * np.cos(np.radians(45))) // 2 * 2 == 78
    # along 30°: 100 µm apart in Y (40 px in the mirror view), 173 µm in X (69 px in the real)
    assert window_px(LinearViews(), VIEWS, row(200.0, 30)) == 40


def test_the_window_is_at_most_the_sizer_s_and_at_least_a_silhouette_s():
    assert window_px(LinearViews(), VIEWS, row(1000.0, 45)) == WINDOW_PX
    assert window_px(LinearViews(), VIEWS, row(1000.0, 45, n=1)) == WINDOW_PX
    assert window_px(LinearViews(), VIEWS, row(100.0, 0)) == MIN_WINDOW_PX  # end-on in mirror
