"""The fields of a calibration file, read into typed values: every field a calibration needs
present, of the right kind and shape, and finite where it must be.

Pure: a function of the parsed YAML mapping. Each problem raises
:class:`dropwatch.geometry.stereo.GeometryError` naming the field by its key path (``P[1][2]``,
``lens.real.k``, ``points[3].x_um``) and what it must be; the loader prefixes the file. What the
values must agree on (the matrices with the stored points and residuals) is checked after, by
:mod:`dropwatch.geometry.calibration_checks`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dropwatch.geometry.refinement import DISTORTION_SCALE_PX
from dropwatch.geometry.stereo import MIN_CALIBRATION_POINTS, GeometryError

VIEWS = ("real", "mirror")
MODELS = ("dlt", "refined", "mirror")
POINT_KEYS = ("x_um", "y_um", "z_um", "u_real_px", "v_real_px", "u_mirror_px", "v_mirror_px",
              "error_3d_um")


def _kind(value: Any) -> str:
    return {dict: "a mapping", list: "a list", str: "text", bool: "true/false",
            type(None): "nothing"}.get(type(value), type(value).__name__)


def _got(value: Any) -> str:
    """What a wrong value is, for a message: its kind, and the value when it is a scalar."""
    kind = _kind(value)
    return kind if value is None or isinstance(value, (dict, list)) else f"{kind} {value!r}"


def _join(where: str, key: Any) -> str:
    if isinstance(key, int):
        return f"{where}[{key}]"
    return f"{where}.{key}" if where else str(key)


def _get(mapping: dict, key: str, where: str) -> Any:
    if key not in mapping:
        raise GeometryError(f"{_join(where, key)} is missing")
    return mapping[key]


def _mapping(value: Any, where: str, what: str = "a mapping") -> dict:
    if not isinstance(value, dict):
        raise GeometryError(f"{where} must be {what}, got {_kind(value)}")
    return value


def _number(value: Any, where: str, *, minimum: float | None = None, positive: bool = False,
            nan_ok: bool = False) -> float:
    """A finite number (NaN too with ``nan_ok``), at least ``minimum``, above 0 if
    ``positive``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise GeometryError(f"{where} must be a number, got {_got(value)}")
    v = float(value)
    if math.isnan(v) and nan_ok:
        return v
    if not math.isfinite(v):
        raise GeometryError(f"{where} is {v}: must be a finite number")
    if positive and not v > 0:
        raise GeometryError(f"{where} is {v:g}: must be > 0")
    if minimum is not None and v < minimum:
        raise GeometryError(f"{where} is {v:g}: must be >= {minimum:g}")
    return v


def _numbers(value: Any, where: str, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        got = f"a list of {len(value)}" if isinstance(value, list) else _kind(value)
        raise GeometryError(f"{where} must be {what} ({n} numbers), got {got}")
    return tuple(_number(v, _join(where, i)) for i, v in enumerate(value))


def matrix_3x4(value: Any, where: str) -> np.ndarray:
    """A 3×4 projection matrix of finite numbers."""
    rows = value if isinstance(value, list) else None
    if rows is None or len(rows) != 3 or not all(isinstance(r, list) and len(r) == 4
                                                 for r in rows):
        got = (f"{len(value)} rows of " + "/".join(
            str(len(r)) if isinstance(r, list) else _kind(r) for r in value)
            if isinstance(value, list) and value else _got(value))
        raise GeometryError(f"{where} must be a 3×4 matrix of numbers, got {got}")
    return np.array([_numbers(r, _join(where, i), 4, "a row") for i, r in enumerate(rows)])


def _view_pair(value: Any, where: str, *, positive: bool = False,
               minimum: float | None = None) -> dict[str, float]:
    m = _mapping(value, where, "a mapping of real and mirror")
    return {v: _number(_get(m, v, where), _join(where, v), positive=positive, minimum=minimum)
            for v in VIEWS}


def lens_terms(value: Any, where: str) -> tuple[tuple[float, float], tuple[float, float], float]:
    """(k, centre_px, scale_px) of one view's lens: two radial terms (k1, k2, as the fit writes
    them; a term it did not estimate is 0), a finite centre, a scale > 0."""
    m = _mapping(value, where, "a mapping with k, centre_px and scale_px")
    k = _numbers(_get(m, "k", where), _join(where, "k"), 2, "the radial terms k1, k2")
    centre = _numbers(_get(m, "centre_px", where), _join(where, "centre_px"), 2,
                      "the distortion centre u, v")
    scale = _number(m.get("scale_px", DISTORTION_SCALE_PX), _join(where, "scale_px"),
                    positive=True)
    return k, centre, scale  # type: ignore[return-value]


def _lenses(value: Any) -> dict[str, tuple]:
    if value is None:
        return {}
    m = _mapping(value, "lens", "a mapping of view (real, mirror) to its lens")
    unknown = [v for v in m if v not in VIEWS]
    if unknown:
        raise GeometryError(f"lens.{unknown[0]}: not a view; valid views: {', '.join(VIEWS)}")
    return {view: lens_terms(d, _join("lens", view)) for view, d in m.items()}


def _points(value: Any) -> dict[str, np.ndarray]:
    if not isinstance(value, list):
        raise GeometryError(f"points must be a list of calibration points, got {_kind(value)}")
    if len(value) < MIN_CALIBRATION_POINTS:
        raise GeometryError(f"points has {len(value)} entries; a calibration is fitted to at "
                            f"least {MIN_CALIBRATION_POINTS}")
    table = np.empty((len(value), len(POINT_KEYS)))
    for i, p in enumerate(value):
        where = _join("points", i)
        p = _mapping(p, where)
        for j, key in enumerate(POINT_KEYS):
            table[i, j] = _number(_get(p, key, where), _join(where, key),
                                  minimum=0.0 if key == "error_3d_um" else None)
    return {"world_um": table[:, 0:3], "uv_real_px": table[:, 3:5],
            "uv_mirror_px": table[:, 5:7], "error_3d_um": table[:, 7]}


def _text(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise GeometryError(f"{where} must be text, got {_got(value)}")
    return value


def _mirror_plane(value: Any) -> dict | None:
    if value is None:
        return None
    m = _mapping(value, "mirror_plane", "a mapping with normal and distance_um")
    return {"normal": list(_numbers(_get(m, "normal", "mirror_plane"), "mirror_plane.normal",
                                    3, "a unit vector")),
            "distance_um": _number(_get(m, "distance_um", "mirror_plane"),
                                   "mirror_plane.distance_um")}


def read_fields(doc: dict) -> dict[str, Any]:
    """The calibration's fields from the file's mapping ``doc``, named as
    :class:`dropwatch.geometry.calibration.Calibration` names them; ``stored_error_3d_um``
    is the residuals' (mean, max). Raise GeometryError for a missing, mistyped, misshapen or
    non-finite field. The fields a version-1 file lacks (model, lens, view weights, measured
    σ, mirror plane) default to a plain DLT."""
    rig = _mapping(_get(doc, "rig", ""), "rig", "a mapping with name and fingerprint")
    res = _mapping(_get(doc, "residuals", ""), "residuals")
    e3 = _mapping(_get(res, "error_3d_um", "residuals"), "residuals.error_3d_um",
                  "a mapping with mean and max")
    model = doc.get("model", "dlt")
    if model not in MODELS:
        raise GeometryError(f"model is {model!r}; valid models: {', '.join(MODELS)}")
    sigma = doc.get("view_sigma_px")
    config = doc.get("config") or {}
    measured = doc.get("measured_sigma_px") or {}
    return dict(
        P=matrix_3x4(_get(doc, "P", ""), "P"), Q=matrix_3x4(_get(doc, "Q", ""), "Q"),
        **_points(_get(doc, "points", "")),
        rms_px=_view_pair(_get(res, "reprojection_rms_px", "residuals"),
                          "residuals.reprojection_rms_px", minimum=0.0),
        stored_error_3d_um=tuple(_number(_get(e3, k, "residuals.error_3d_um"),
                                         f"residuals.error_3d_um.{k}", minimum=0.0)
                                 for k in ("mean", "max")),
        condition=_view_pair(_get(res, "condition_number", "residuals"),
                             "residuals.condition_number", minimum=0.0),
        rig_name=_text(_get(rig, "name", "rig"), "rig.name"),
        rig_fingerprint=_text(_get(rig, "fingerprint", "rig"), "rig.fingerprint"),
        # NaN: calibrated from frames of unknown delay
        delay_us=_number(_get(doc, "delay_us", ""), "delay_us", minimum=0.0, nan_ok=True),
        created=str(_get(doc, "created", "")),
        config=_mapping(config, "config"),
        model=model, lens=_lenses(doc.get("lens")),
        view_sigma_px=None if sigma is None else _view_pair(sigma, "view_sigma_px",
                                                            positive=True),
        measured_sigma_px=_mapping(measured, "measured_sigma_px"),
        mirror_plane=_mirror_plane(doc.get("mirror_plane")),
    )
