"""Scene calibration: point sets, the DLT fit of P and Q with its residuals, and the file.

Pure functions except :func:`save_calibration` / :func:`load_calibration`, which read and write
the calibration file (YAML). The stage-driven procedure that gathers the targets is in
:mod:`dropwatch.monitor.calibration_procedure`.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import itertools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from dropwatch.geometry import (calibration_checks, calibration_fields, compiled_triangulation,
                                refinement, stereo)
from dropwatch.geometry.calibration_fields import MODELS, VIEWS
from dropwatch.validation import load_yaml_mapping

FORMAT_VERSION = 2  # 2 added the model, lens and view weights; version 1 files still load
READABLE_VERSIONS = (1, 2)


class CalibrationError(ValueError):
    """A calibration cannot be made, read, or used with this rig; the message says why."""


def cube_points_um(centre_um, cube_um: float) -> np.ndarray:
    """The paper's 27 targets: vertices, edge midpoints, face centres and centre of a cube."""
    half = cube_um / 2.0
    offsets = np.array(list(itertools.product((-half, 0.0, half), repeat=3)))
    return np.asarray(centre_um, dtype=float) + offsets


def grid_points_um(centre_um, span_um: float, n: int) -> np.ndarray:
    """An n×n×n grid spanning a cube of edge ``span_um`` (the paper's accuracy test uses 10)."""
    axis = np.linspace(-span_um / 2.0, span_um / 2.0, n)
    return np.asarray(centre_um, dtype=float) + np.array(list(itertools.product(axis, repeat=3)))


@dataclass(frozen=True)
class Lens:
    """Radial distortion of one view (:mod:`dropwatch.geometry.refinement`'s model): the observed
    pixel is
    ``distort(ideal)``; triangulation undistorts centroids first."""

    k: tuple[float, float]
    centre_px: tuple[float, float]
    scale_px: float = refinement.DISTORTION_SCALE_PX

    def distort(self, uv_px) -> np.ndarray:
        return refinement.distort_px(uv_px, self.k, self.centre_px, self.scale_px)

    def undistort(self, uv_px) -> np.ndarray:
        return refinement.undistort_px(uv_px, self.k, self.centre_px, self.scale_px)

    def to_dict(self) -> dict:
        return {"k": [float(v) for v in self.k], "centre_px": [float(v) for v in self.centre_px],
                "scale_px": float(self.scale_px)}


_triangulate_one = compiled_triangulation.triangulate_one


class CalibratedPair:
    """Everything triangulation needs from a calibration, arranged once per run: each view's
    centroids undistorted (when the model has a lens), then Eq. 10, weighted by the views'
    centroid precision when the calibration measured it (equal weights otherwise)."""

    def __init__(self, P, Q, lens: dict[str, Lens] | None = None,
                 view_sigma_px: tuple[float, float] | None = None) -> None:
        self.lens = dict(lens or {})
        # the projections themselves, for what needs more than triangulation (the epipolar
        # geometry of many droplets' correspondence)
        self.P, self.Q = np.array(P, dtype=float), np.array(Q, dtype=float)
        self.P.setflags(write=False)
        self.Q.setflags(write=False)
        self.stereo = stereo.StereoPair(P, Q, view_sigma_px or (1.0, 1.0))
        # per view (k1, k2, centre u, centre v, scale) for the compiled solver
        floats = {view: (float(lens.k[0]), float(lens.k[1]), float(lens.centre_px[0]),
                         float(lens.centre_px[1]), float(lens.scale_px))
                  for view, lens in self.lens.items()}
        self._packed = compiled_triangulation.pack(self.stereo.thirds, self.stereo.rows, P, Q,
                                     floats.get("real"), floats.get("mirror"))

    @property
    def packed(self) -> np.ndarray:
        """The pair as :mod:`dropwatch.geometry.compiled_triangulation`'s kernels read it."""
        return self._packed

    def ideal_px(self, view: str, uv_px) -> np.ndarray:
        lens = self.lens.get(view)
        uv_px = np.asarray(uv_px, dtype=float)
        return uv_px if lens is None else lens.undistort(uv_px)

    def project(self, view: str, world_um) -> np.ndarray:
        """Where ``world_um`` (…×3) images in ``view``, observed px (lens applied), as
        :meth:`Calibration.project`."""
        uv = stereo.project(self.P if view == "real" else self.Q, world_um)
        lens = self.lens.get(view)
        return uv if lens is None else lens.distort(uv)

    def triangulate_one(self, u_real_px: float, v_real_px: float, u_mirror_px: float,
                        v_mirror_px: float) -> tuple[float, float, float, float]:
        """One droplet, the live loop's case, compiled
        (:mod:`dropwatch.geometry.compiled_triangulation`): (x, y, z)
        µm and the RMS reprojection residual (px, undistorted)."""
        return _triangulate_one(self._packed, u_real_px, v_real_px, u_mirror_px, v_mirror_px)

    def triangulate(self, uv_real_px, uv_mirror_px) -> tuple[np.ndarray, np.ndarray]:
        """Stage positions (…×3, µm) and the RMS reprojection residual (px, undistorted) as
        :func:`dropwatch.geometry.stereo.triangulate` gives them."""
        return compiled_triangulation.triangulate_batch(self._packed, uv_real_px, uv_mirror_px)


@dataclass(frozen=True)
class Calibration:
    """P and Q with what they were made from and how well they fit.

    ``error_3d_um`` is, per calibration point, the distance between the stage position and the
    point triangulated from its own image centroids; ``rms_px`` is the reprojection RMS per view
    (through the model's lens, when it has one). ``model`` is how P and Q were fitted (see
    :data:`MODELS`); ``lens`` the radial distortion per view (empty: none); ``view_sigma_px``
    the centroid precision per view that weights triangulation (None: equal weights, Eq. 10),
    and ``measured_sigma_px`` what calibration measured of it, with its ``source``.
    """

    P: np.ndarray
    Q: np.ndarray
    world_um: np.ndarray
    uv_real_px: np.ndarray
    uv_mirror_px: np.ndarray
    rms_px: dict[str, float]
    error_3d_um: np.ndarray
    condition: dict[str, float]
    rig_name: str = ""
    rig_fingerprint: str = ""
    delay_us: float = float("nan")
    created: str = ""
    config: dict[str, Any] = field(default_factory=dict)
    model: str = "dlt"
    lens: dict[str, Lens] = field(default_factory=dict)
    view_sigma_px: dict[str, float] | None = None
    measured_sigma_px: dict[str, Any] = field(default_factory=dict)
    mirror_plane: dict[str, Any] | None = None

    @property
    def mean_error_3d_um(self) -> float:
        return float(np.mean(self.error_3d_um))

    def pair(self, weighted: bool = True) -> CalibratedPair:
        """The triangulator for this calibration (``weighted=False``: equal view weights)."""
        sigma = self.view_sigma_px if weighted else None
        return CalibratedPair(self.P, self.Q, self.lens,
                              None if sigma is None else (sigma["real"], sigma["mirror"]))

    def project(self, view: str, world_um) -> np.ndarray:
        """Where the model images ``world_um`` (…×3) in ``view``, px (lens applied)."""
        uv = stereo.project(self.P if view == "real" else self.Q, world_um)
        lens = self.lens.get(view)
        return uv if lens is None else lens.distort(uv)

    def summary(self) -> str:
        weights = ("equal view weights" if self.view_sigma_px is None else
                   "views weighted {:.4f}/{:.4f} px".format(self.view_sigma_px["real"],
                                                           self.view_sigma_px["mirror"]))
        terms = max((int(np.count_nonzero(lens.k)) for lens in self.lens.values()), default=0)
        lens = f", {terms}-term lens" if terms else ""
        return (f"{len(self.world_um)} points, model {self.model}{lens}; reprojection RMS real "
                f"{self.rms_px['real']:.3f} px, mirror {self.rms_px['mirror']:.3f} px; 3-D "
                f"residual mean {self.mean_error_3d_um:.3f} µm, max "
                f"{float(np.max(self.error_3d_um)):.3f} µm; {weights}")


def _fit_model(model: str, radial_terms: int, world_um, uv_a, uv_b, P, Q, sigma, centre_px):
    """P, Q, lens per view and the mirror plane (or None) of ``model``, started from the DLT."""
    if model == "dlt":
        return P, Q, {}, None
    if model == "refined":
        P, k_a, rep_a = refinement.refine_projection(P, world_um, uv_a, radial=radial_terms,
                                                 centre_px=centre_px)
        Q, k_b, rep_b = refinement.refine_projection(Q, world_um, uv_b, radial=radial_terms,
                                                 centre_px=centre_px)
        lens = ({"real": Lens(tuple(k_a), rep_a.centre_px, rep_a.scale_px),
                 "mirror": Lens(tuple(k_b), rep_b.centre_px, rep_b.scale_px)}
                if radial_terms else {})
        return P, Q, lens, None
    if model == "mirror":
        from dropwatch.geometry.mirror_model import fit_mirror_model  # the 14-parameter joint fit

        fit = fit_mirror_model(world_um, uv_a, uv_b, P0=P, Q0=Q, radial=radial_terms,
                               centre_px=centre_px, weights=sigma)
        shared = Lens(tuple(map(float, fit.k)), tuple(map(float, fit.centre_px)),
                      float(fit.scale_px))  # one lens images both views
        plane = {"normal": [float(v) for v in fit.normal],
                 "distance_um": float(fit.distance_um)}
        return fit.P, fit.Q, ({"real": shared, "mirror": shared} if radial_terms else {}), plane
    raise CalibrationError(f"unknown calibration model {model!r}; valid choices: "
                           f"{', '.join(MODELS)}")


def fit_calibration(world_um, uv_real_px, uv_mirror_px, *, model: str = "dlt",
                    radial_terms: int = 0, view_sigma_px: dict[str, float] | None = None,
                    measured_sigma_px: dict[str, Any] | None = None,
                    distortion_centre_px: tuple[float, float] | None = None,
                    **meta) -> Calibration:
    """Fit P (direct view) and Q (mirror view) by normalised DLT, then by ``model`` (see
    :data:`MODELS`) with ``radial_terms`` distortion coefficients about
    ``distortion_centre_px`` (give the frame centre: a magnifying lens's narrow field leaves
    the principal point of a DLT, the fallback, poorly determined); ``view_sigma_px`` weights
    the views (in the mirror fit and in triangulation). Raise :class:`CalibrationError` for a
    degenerate point set."""
    world_um = np.asarray(world_um, dtype=float)
    uv_real_px = np.asarray(uv_real_px, dtype=float)
    uv_mirror_px = np.asarray(uv_mirror_px, dtype=float)
    sigma = None if view_sigma_px is None else (float(view_sigma_px["real"]),
                                                float(view_sigma_px["mirror"]))
    try:
        P = stereo.dlt_projection(world_um, uv_real_px)
        Q = stereo.dlt_projection(world_um, uv_mirror_px)
        condition = {"real": stereo.condition_number(world_um, uv_real_px),
                     "mirror": stereo.condition_number(world_um, uv_mirror_px)}
        P, Q, lens, plane = _fit_model(model, radial_terms, world_um, uv_real_px, uv_mirror_px,
                                       P, Q, sigma, distortion_centre_px)
    except stereo.GeometryError as exc:
        raise CalibrationError(str(exc)) from exc
    cal = Calibration(
        P=P, Q=Q, world_um=world_um, uv_real_px=uv_real_px, uv_mirror_px=uv_mirror_px,
        rms_px={}, error_3d_um=np.zeros(len(world_um)), condition=condition,
        created=meta.pop("created", None) or _dt.datetime.now(_dt.timezone.utc).isoformat(
            timespec="seconds"),
        model=model, lens=lens,
        view_sigma_px=None if sigma is None else {"real": sigma[0], "mirror": sigma[1]},
        measured_sigma_px=dict(measured_sigma_px or {}), mirror_plane=plane, **meta)
    try:
        check_lenses(cal)
    except stereo.GeometryError as exc:
        raise CalibrationError(str(exc)) from exc
    rms, error_3d_um = residuals(cal)
    return dataclasses.replace(cal, rms_px=rms, error_3d_um=error_3d_um)


def residuals(cal: Calibration) -> tuple[dict[str, float], np.ndarray]:
    """The reprojection RMS per view (px, through the lens) and the 3-D error per point (µm) of
    ``cal``'s points through its model: what the fit stores, and the load checks again."""
    X, _ = cal.pair().triangulate(cal.uv_real_px, cal.uv_mirror_px)
    rms = {view: stereo.rms(np.linalg.norm(cal.project(view, cal.world_um) - uv, axis=1))
           for view, uv in zip(VIEWS, (cal.uv_real_px, cal.uv_mirror_px))}
    return rms, np.linalg.norm(X - cal.world_um, axis=1)


def check_lenses(cal: Calibration) -> None:
    """Raise GeometryError unless each lens can be undone over the calibrated field
    (:func:`dropwatch.geometry.calibration_checks.check_lens_range`)."""
    for view, lens in cal.lens.items():
        observed = cal.uv_real_px if view == "real" else cal.uv_mirror_px
        name = "P" if view == "real" else "Q"
        ideal = stereo.project(cal.P if view == "real" else cal.Q, cal.world_um)
        bad = np.flatnonzero(~np.isfinite(ideal).all(axis=1))
        if bad.size:
            raise stereo.GeometryError(
                f"{name} sends stored point {int(bad[0])} to no finite pixel (it lies on the "
                "view's principal plane): the matrix was changed after the fit; calibrate again")
        calibration_checks.check_lens_range(f"lens.{view}", lens.k, lens.centre_px,
                                            lens.scale_px, np.concatenate([observed, ideal]))


def check_rig(cal: Calibration, rig_name: str, fingerprint: str, source: str) -> None:
    """Raise :class:`CalibrationError` unless ``cal`` was made on this rig."""
    if cal.rig_name != rig_name:
        raise CalibrationError(f"{source}: made for rig {cal.rig_name!r}, but the config is rig "
                               f"{rig_name!r}")
    if cal.rig_fingerprint != fingerprint:
        raise CalibrationError(
            f"{source}: made with different camera settings or views (fingerprint "
            f"{cal.rig_fingerprint} vs the config's {fingerprint}); calibrate again")


def _floats(a: np.ndarray) -> list:
    return np.asarray(a, dtype=float).tolist()


def _plain(value):
    """numpy scalars and arrays inside ``value`` as plain floats and lists, for YAML."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def save_calibration(cal: Calibration, path: str | Path) -> None:
    points = [
        {"x_um": w[0], "y_um": w[1], "z_um": w[2], "u_real_px": a[0], "v_real_px": a[1],
         "u_mirror_px": b[0], "v_mirror_px": b[1], "error_3d_um": e}
        for w, a, b, e in zip(_floats(cal.world_um), _floats(cal.uv_real_px),
                              _floats(cal.uv_mirror_px), _floats(cal.error_3d_um))
    ]
    doc = {
        "dropwatch_calibration": FORMAT_VERSION,
        "rig": {"name": cal.rig_name, "fingerprint": cal.rig_fingerprint},
        "created": cal.created,
        "delay_us": float(cal.delay_us),
        "model": cal.model,
        "P": _floats(cal.P),
        "Q": _floats(cal.Q),
        "lens": {view: lens.to_dict() for view, lens in cal.lens.items()},
        "view_sigma_px": (None if cal.view_sigma_px is None else
                          {k: float(v) for k, v in cal.view_sigma_px.items()}),
        "measured_sigma_px": _plain(cal.measured_sigma_px),
        "mirror_plane": _plain(cal.mirror_plane),
        "residuals": {
            "reprojection_rms_px": {k: float(v) for k, v in cal.rms_px.items()},
            "error_3d_um": {"mean": cal.mean_error_3d_um,
                            "max": float(np.max(cal.error_3d_um))},
            "condition_number": {k: float(v) for k, v in cal.condition.items()},
        },
        "points": points,
        "config": cal.config,
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(f"{path}.tmp")
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
    tmp.replace(path)  # never leave a half-written calibration behind


def load_calibration(path: str | Path) -> Calibration:
    """The calibration in ``path``, checked: every field present with its shape, finite
    full-rank projections forming a stereo pair, lenses that can be undone, and the stored
    points reprojecting to the stored residuals. Raise :class:`CalibrationError` naming the
    file and what is wrong."""
    doc = load_yaml_mapping(Path(path), CalibrationError, "calibration fields")
    if doc.get("dropwatch_calibration") not in READABLE_VERSIONS:
        raise CalibrationError(f"{path}: not a dropwatch calibration file (format "
                               f"{' or '.join(map(str, READABLE_VERSIONS))})")
    try:
        fields = calibration_fields.read_fields(doc)
        stored_mean_max = fields.pop("stored_error_3d_um")
        fields["lens"] = {view: Lens(*terms) for view, terms in fields["lens"].items()}
        cal = Calibration(**fields)
        for name, M, uv in (("P", cal.P, cal.uv_real_px), ("Q", cal.Q, cal.uv_mirror_px)):
            calibration_checks.check_projection(name, M, cal.world_um, uv)
        calibration_checks.check_pair(cal.P, cal.Q, cal.world_um, cal.uv_real_px,
                                      cal.uv_mirror_px)
        # An edited file may put a stored point on a view's principal plane: the division
        # gives inf, which the checks refuse in their one line (no RuntimeWarning besides).
        with np.errstate(divide="ignore", invalid="ignore"):
            check_lenses(cal)
            rms, error_3d_um = residuals(cal)
        calibration_checks.check_residuals(rms, cal.rms_px, error_3d_um, cal.error_3d_um,
                                           stored_mean_max)
    except stereo.GeometryError as exc:
        raise CalibrationError(f"{path}: {exc}") from None
    return cal
