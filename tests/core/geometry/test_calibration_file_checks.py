"""A calibration file is checked when loaded (issue 15): every field present with its shape,
finite numbers, full-rank P and Q forming a stereo pair, lenses that can be undone, and the
stored points reprojecting to the stored residuals. Each corrupt file is one named case, refused
with a CalibrationError of one line naming the file and what is wrong."""

import copy
import math
import warnings

import numpy as np
import pytest
import yaml

from dropwatch.geometry import calibration_checks, refinement, stereo
from dropwatch.geometry.calibration import (CalibrationError, cube_points_um, fit_calibration,
                                            load_calibration, save_calibration)

from helpers import look_at_camera

P = look_at_camera((0, -50_000, 0), (0, 0, 0))
Q = look_at_camera((-50_000, 800, 30), (0, 0, 0), pp=(480, 240))
CENTRE_PX = (320.0, 240.0)


@pytest.fixture(scope="module")
def doc(tmp_path_factory):
    """The mapping of a saved calibration with a one-term lens and view weights, as
    ``dropwatch calibrate`` writes one."""
    rng = np.random.default_rng(0)
    world = cube_points_um((0, 0, 0), 400)
    uv = [refinement.distort_px(stereo.project(M, world), (0.5,), CENTRE_PX)
          + rng.normal(0, 0.02, (27, 2)) for M in (P, Q)]
    cal = fit_calibration(world, *uv, model="refined", radial_terms=1,
                          distortion_centre_px=CENTRE_PX,
                          view_sigma_px={"real": 0.02, "mirror": 0.03},
                          rig_name="bench", rig_fingerprint="abc", delay_us=400.0)
    path = tmp_path_factory.mktemp("cal") / "good.yaml"
    save_calibration(cal, path)
    return yaml.safe_load(path.read_text())


def write(tmp_path, doc, edit=None, name="cal.yaml"):
    d = copy.deepcopy(doc)
    if edit is not None:
        edit(d)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return path


def refused(tmp_path, doc, edit) -> str:
    """The one-line error loading ``doc`` edited by ``edit`` gives, without the file's name
    (which it must start with)."""
    path = write(tmp_path, doc, edit)
    with pytest.raises(CalibrationError) as info:
        load_calibration(path)
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"{path}: ")
    return text[len(f"{path}: "):]


def test_the_saved_file_loads_as_it_was_fitted(tmp_path, doc):
    cal = load_calibration(write(tmp_path, doc))
    assert cal.model == "refined" and set(cal.lens) == {"real", "mirror"}
    assert cal.rms_px == doc["residuals"]["reprojection_rms_px"]


def test_nan_in_P_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["P"][0].__setitem__(0, math.nan))
    assert msg == "P[0][0] is nan: must be a finite number"


def test_inf_in_Q_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["Q"][1].__setitem__(2, math.inf))
    assert msg == "Q[1][2] is inf: must be a finite number"


def test_a_nan_lens_term_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["lens"]["real"]["k"].__setitem__(0, math.nan))
    assert msg == "lens.real.k[0] is nan: must be a finite number"


@pytest.mark.parametrize("name", ["P", "Q"])
def test_a_huge_finite_entry_is_refused_not_an_svd_traceback(tmp_path, doc, name):
    """Found by the fuzz test at 8× its CI cases: Q[2][2] = 1e308 overflowed the rank check's
    normalisation, and numpy's SVD raised LinAlgError."""
    msg = refused(tmp_path, doc, lambda d: d[name][2].__setitem__(2, 1e308))
    assert msg == (f"{name} holds numbers too large to be a camera's projection (they overflow "
                   "once normalised); calibrate again")


def test_a_lens_centre_too_far_to_square_is_refused_naming_it(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["lens"]["real"]["centre_px"].__setitem__(0, 1e308))
    assert msg.startswith("lens.real: centre_px (1e+308, ") and "too far from the image" in msg


def test_a_point_on_the_principal_plane_is_refused_without_a_warning(tmp_path, doc):
    """Found by the fuzz test (P[2][3] = 0): a stored point projected by a division by zero,
    and numpy's RuntimeWarning was printed beside the one-line error."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        msg = refused(tmp_path, doc, lambda d: d["P"][2].__setitem__(3, 0.0))
    assert msg.startswith("P sends stored point ") and "principal plane" in msg


def test_rank_1_matrices_are_refused(tmp_path, doc):
    def rank1(d):
        for key in ("P", "Q"):
            d[key] = [[f * v for v in d[key][0]] for f in (1, 2, 3)]
    assert refused(tmp_path, doc, rank1).startswith("P has rank 1, not 3 ")


def test_P_with_row_1_equal_to_row_0_is_refused_as_rank_2(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["P"].__setitem__(1, list(d["P"][0])))
    assert msg.startswith("P has rank 2, not 3 ") and "not a camera's projection" in msg


def test_P_all_zeros_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d.__setitem__("P", [[0.0] * 4] * 3))
    assert msg.startswith("P has rank 0, not 3 ")


def test_Q_equal_to_P_is_refused_as_no_stereo_pair(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d.__setitem__("Q", copy.deepcopy(d["P"])))
    assert msg.startswith("P and Q do not form a stereo pair ")


def test_a_lens_scale_of_zero_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["lens"]["real"].__setitem__("scale_px", 0))
    assert msg == "lens.real.scale_px is 0: must be > 0"


def test_view_sigma_without_mirror_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["view_sigma_px"].pop("mirror"))
    assert msg == "view_sigma_px.mirror is missing"


def test_a_lens_k_of_one_term_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["lens"]["mirror"].__setitem__("k", [0.5]))
    assert msg == "lens.mirror.k must be the radial terms k1, k2 (2 numbers), got a list of 1"


def test_a_lens_that_is_a_list_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d.__setitem__("lens", [1, 2]))
    assert msg == "lens must be a mapping of view (real, mirror) to its lens, got a list"


@pytest.mark.parametrize("where, expected", [
    (("points",), "points is missing"),
    (("residuals",), "residuals is missing"),
    (("residuals", "reprojection_rms_px"), "residuals.reprojection_rms_px is missing"),
    (("rig", "fingerprint"), "rig.fingerprint is missing"),
    (("delay_us",), "delay_us is missing"),
    (("lens", "real", "centre_px"), "lens.real.centre_px is missing"),
    (("points", 3, "v_mirror_px"), "points[3].v_mirror_px is missing"),
])
def test_missing_fields_are_refused_naming_the_field(tmp_path, doc, where, expected):
    def drop(d):
        for key in where[:-1]:
            d = d[key]
        del d[where[-1]]
    assert refused(tmp_path, doc, drop) == expected


@pytest.mark.parametrize("key, value, expected", [
    ("P", [[1.0, 2.0, 3.0]] * 3, "P must be a 3×4 matrix of numbers, got 3 rows of 3/3/3"),
    ("Q", [[1.0] * 4] * 4, "Q must be a 3×4 matrix of numbers, got 4 rows of 4/4/4/4"),
    ("Q", [[1.0] * 4, [1.0] * 2, 5], "Q must be a 3×4 matrix of numbers, got 3 rows of "
                                     "4/2/int"),
    ("P", "eye", "P must be a 3×4 matrix of numbers, got text 'eye'"),
    ("points", {"x_um": 1}, "points must be a list of calibration points, got a mapping"),
    ("view_sigma_px", [0.1, 0.2], "view_sigma_px must be a mapping of real and mirror, got a "
                                  "list"),
    ("model", "bundle", "model is 'bundle'; valid models: dlt, refined, mirror"),
])
def test_wrong_shapes_and_kinds_are_refused(tmp_path, doc, key, value, expected):
    assert refused(tmp_path, doc, lambda d: d.__setitem__(key, value)) == expected


def test_too_few_points_are_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d.__setitem__("points", d["points"][:5]))
    assert msg == "points has 5 entries; a calibration is fitted to at least 6"


def test_a_matrix_edited_after_the_fit_is_refused_by_its_residuals(tmp_path, doc):
    # A millionth of the translation: still a full-rank camera, 0.05 px off in the image.
    msg = refused(tmp_path, doc, lambda d: d["P"][0].__setitem__(3, d["P"][0][3] * 1.000001))
    assert msg.startswith("the stored points reproject with RMS ") and "real view" in msg


def test_a_point_moved_after_the_fit_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["points"][4].__setitem__("y_um", 1.0))
    assert msg.startswith("the stored points reproject with RMS ")


def test_a_lens_term_changed_after_the_fit_is_refused(tmp_path, doc):
    def edit(d):
        d["lens"]["mirror"]["k"][0] *= 1.01
    msg = refused(tmp_path, doc, edit)
    assert msg.startswith("the stored points reproject with RMS ") and "mirror view" in msg


def test_a_stored_3d_error_that_is_not_the_points_is_refused(tmp_path, doc):
    msg = refused(tmp_path, doc, lambda d: d["points"][2].__setitem__("error_3d_um", 0.5))
    assert msg.startswith("point 2 triangulates ") and "(1 of 27 points disagree)" in msg
    msg = refused(tmp_path, doc, lambda d: d["residuals"]["error_3d_um"].__setitem__("max", 9.0))
    assert msg.startswith("residuals.error_3d_um.max is 9 µm, but the points' errors give ")


def test_rounding_of_the_stored_numbers_is_within_the_tolerance(tmp_path, doc):
    # Every stored number moved by up to 4 ulps, as another machine's arithmetic might: loads.
    rng = np.random.default_rng(1)

    def nudge(value):
        if isinstance(value, float):
            return float(value + np.spacing(value) * rng.integers(-4, 5))
        if isinstance(value, list):
            return [nudge(v) for v in value]
        if isinstance(value, dict):
            return {k: nudge(v) for k, v in value.items()}
        return value

    def edit(d):
        for key in ("P", "Q", "lens", "points"):
            d[key] = nudge(d[key])
    load_calibration(write(tmp_path, doc, edit))


def test_a_lens_that_folds_the_calibrated_field_is_refused(tmp_path, doc):
    def fold(d):
        for view in ("real", "mirror"):
            d["lens"][view]["k"] = [-40.0, 0.0]  # slope 1 − 120ρ²: zero at 91 px
    msg = refused(tmp_path, doc, fold)
    assert msg.startswith("lens.real: k (-40, 0) folds the image inside the calibrated field "
                          "(the radial map stops increasing 91 px from the centre, the points "
                          "reach 114 px)")


def test_the_fold_radius_is_where_the_slope_reaches_zero():
    for k in ((-8.0, 0.0), (-10.0, 44.0), (0.5, -2.0)):
        t = calibration_checks.fold_radius_squared(*k)
        assert 1 + 3 * k[0] * t + 5 * k[1] * t * t == pytest.approx(0.0, abs=1e-12)
    assert calibration_checks.fold_radius_squared(0.5, 0.0) == math.inf
    assert calibration_checks.fold_radius_squared(-1.0, 1.0) == math.inf  # 9 < 20: no root


def test_the_lens_range_is_where_the_radial_map_keeps_increasing():
    uv = np.array([[320.0 + 300.0, 240.0]])  # 0.3 of the 1000 px scale from the centre
    # slope 1 + 3 k1 ρ² at ρ = 0.3: zero for k1 = −1/0.27
    calibration_checks.check_lens_range("lens.real", (-3.6, 0.0), CENTRE_PX, 1000.0, uv)
    with pytest.raises(stereo.GeometryError, match="folds the image"):
        calibration_checks.check_lens_range("lens.real", (-3.8, 0.0), CENTRE_PX, 1000.0, uv)
    # k1 < 0 < k2: the least slope, 1 − 9k1²/(20k2), is inside the field (t = −3k1/(10k2) <
    # 0.09) while the slope at the edge is positive (0.08 for k2 = 44)
    calibration_checks.check_lens_range("lens.real", (-10.0, 50.0), CENTRE_PX, 1000.0, uv)
    with pytest.raises(stereo.GeometryError, match="folds the image"):
        calibration_checks.check_lens_range("lens.real", (-10.0, 44.0), CENTRE_PX, 1000.0, uv)


def test_an_unknown_delay_loads_but_an_infinite_one_is_refused(tmp_path, doc):
    cal = load_calibration(write(tmp_path, doc, lambda d: d.__setitem__("delay_us", math.nan)))
    assert math.isnan(cal.delay_us)
    msg = refused(tmp_path, doc, lambda d: d.__setitem__("delay_us", math.inf))
    assert msg == "delay_us is inf: must be a finite number"
