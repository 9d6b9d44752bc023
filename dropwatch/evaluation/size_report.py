"""The ``size`` section's tables, plot and notes, from the figures :mod:`.size` measured."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from dropwatch.evaluation import targets
from dropwatch.evaluation.size_shots import METHODS, PRODUCT, Shot
from dropwatch.storage.report_files import Section, Table

LABELS = {"full": "full blur-aware fit (measure)",
          "sizer": "DropletSizer (the loop), fitted at one point, across the cube",
          "sizer_parked": "DropletSizer (the loop), fitted at each point",
          "naive": "naive 50 %-contour extents"}


def _get(stats: dict, key: str) -> float:
    value = stats.get(key)
    return float("nan") if value is None else value


def _method_rows(summary: dict) -> list[list]:
    rows = []
    for m in METHODS:
        s = summary[m]["all"]
        by_pol = summary[m]["by_polarity"]
        rows.append([LABELS[m], f"{s['measured']}/{s['shots']}", _get(s, "mean_abs_pct"),
                     _get(s, "max_abs_pct"), _get(s, "bias_pct"),
                     *[_get(by_pol.get(p, {}), "mean_abs_pct") for p in ("dark", "bright")]])
    return rows


def tables(section: Section, spheres: list[Shot], plain: list[Shot],
           spheroid_shots: list[Shot]) -> None:
    f = section.figures
    head = ["method", "measured", "mean |error| %", "max |error| %", "bias %",
            "dark: mean |error| %", "bright: mean |error| %"]
    section.tables.append(Table(
        f"Volume error of spheres, {len(f['diameters_um'])} diameters × {f['points']} points × "
        "2 polarities", head, _method_rows(f["spheres"])))
    diameters = f["diameters_um"]
    section.tables.append(Table(
        "Mean |volume error| % (bias %) per diameter, spheres",
        ["diameter µm", *[LABELS[m] for m in METHODS]],
        [[d, *[_cell(f["spheres"][m]["by_diameter_um"].get(d, {})) for m in METHODS]]
         for d in diameters]))
    if f["no_distortion"] is not None:
        rows = []
        for m in METHODS:
            on, off = f["spheres"][m]["all"], f["no_distortion"][m]["all"]
            rows.append([LABELS[m], _get(on, "mean_abs_pct"), _get(on, "bias_pct"),
                         _get(off, "mean_abs_pct"), _get(off, "bias_pct"),
                         _get(on, "bias_pct") - _get(off, "bias_pct")])
        section.tables.append(Table(
            "The lens distortion's share (spheres; the rig without distortion calibrated again)",
            ["method", "with: mean |error| %", "with: bias %", "without: mean |error| %",
             "without: bias %", "distortion's share of the bias, %"], rows))
    if f["spheroids"] is not None:
        aspects = sorted({round(s.aspect, 3) for s in spheroid_shots})
        section.tables.append(Table(
            "Spheroids: mean |volume error| % (bias %) per aspect (vertical ÷ horizontal axis)",
            ["aspect", *[LABELS[m] for m in METHODS]],
            [[a, *[_cell(f["spheroids"][m]["by_aspect"].get(a, {})) for m in METHODS]]
             for a in aspects]))
    rep = f["repeatability"]
    section.tables.append(Table(
        f"Repeatability: 1 σ of the volume, % of its mean, {rep['frames']} frames of a droplet "
        "at rest", ["diameter µm", *[LABELS[m] for m in METHODS]],
        [[d, *[_nan(row[m]) for m in METHODS]] for d, row in rep["by_diameter_um"].items()]))
    section.tables.append(Table("Targets (issue 16)", ["target", "required", "method",
                                                       "measured", "met"], _checks(f)))


def _nan(value) -> float:
    return float("nan") if value is None else value


def _cell(stats: dict) -> str:
    if not stats.get("measured"):
        return "n/a"
    return f"{stats['mean_abs_pct']:.2f} ({stats['bias_pct']:+.2f})"


def _checks(f: dict) -> list[list]:
    rows = []
    for m in PRODUCT:
        met = f["met"][m]
        rows.append(["spheres 20–70 µm, mirror defocused: mean |volume error| %",
                     f"≤ {targets.SIZE_SPHERE_MEAN_ABS_PCT}", m,
                     _get(f["spheres"][m]["all"], "mean_abs_pct"), met["spheres"]])
        rows.append([f"spheroids of aspect up to {targets.SIZE_SPHEROID_MAX_ASPECT}: mean "
                     "|volume error| %", f"≤ {targets.SIZE_SPHEROID_MEAN_ABS_PCT}", m,
                     (_get(f["spheroids"][m]["all"], "mean_abs_pct")
                      if f["spheroids"] is not None else "not measured"),
                     "n/a" if met["spheroids"] is None else met["spheroids"]])
        rows.append(["repeatability, 1 σ of the volume %, worst diameter",
                     f"≤ {targets.SIZE_REPEATABILITY_PCT}", m,
                     _nan(f["repeatability"][f"worst_{m}_pct"]), met["repeatability"]])
    return rows


def notes(section: Section, spheroid_why: str) -> None:
    f = section.figures
    blur = f["blur_px"]
    section.notes.append(
        "Each shot is one frame of the simulated camera (noise on) with the stage at a point of "
        f"the calibrated cube ({f['points']} points), detected and triangulated by the rig's "
        "detector and calibration, then sized; the truth is the droplet the simulator jetted. "
        f"The mirror view's blur σ covered {_range(blur['mirror_true_px'])} px (the direct "
        f"view's {_range(blur['real_true_px'])} px); the fit estimated "
        f"{_range(blur['mirror_fitted_px'])} px from the images.")
    section.notes.append(
        "The naive method takes each view's 50 %-contour width and height at the same local "
        "scales and the ellipsoid they span; blur shrinks a 50 % contour by about σ²/(2r), so "
        "it underestimates most where the mirror view is most defocused and the droplet smallest.")
    section.notes.append(
        f"Anchors: shadow imaging by one camera, about {targets.SIZE_ANCHOR_ONE_CAMERA_CV_PCT:g} "
        "% coefficient of variation (a 2025 comparison); two orthogonal views, under "
        f"{targets.SIZE_ANCHOR_TWO_VIEWS_PCT:g} % for axisymmetric drops.")
    if spheroid_why:
        section.notes.append(spheroid_why + ".")
    section.notes.append(
        "Every shot is at the calibration's delay with the monitor's pulse width "
        f"({f['pulse_width_us']:g} µs); the bright-polarity shots use the dark rig's calibration "
        "(the same optics). Median ms per droplet: "
        + ", ".join(f"{m} {f['ms_per_droplet'][m]:.1f}" for m in METHODS) + ".")


def _range(pair) -> str:
    return "n/a" if pair is None else f"{pair[0]:.2f}–{pair[1]:.2f}"


def plot(spheres: list[Shot], spheroid_shots: list[Shot]) -> Figure:
    """Volume error of every shot against its diameter (left) and its mirror blur (right)."""
    fig = Figure(figsize=(11, 3.8))
    left, right = fig.subplots(1, 2)
    markers = {"full": "o", "sizer": "x", "sizer_parked": "+", "naive": "v"}
    for i, m in enumerate(METHODS):
        d = np.array([s.diameter_um for s in spheres]) + (i - 1.5) * 1.0
        e = np.array([s.error_pct(m) for s in spheres])
        blur = np.array([s.true_blur_px.get("mirror", np.nan) for s in spheres])
        left.plot(d, e, markers[m], ms=4, alpha=0.6, label=LABELS[m])
        right.plot(blur, e, markers[m], ms=4, alpha=0.6, label=LABELS[m])
    if spheroid_shots:
        e = np.array([s.error_pct("full") for s in spheroid_shots])
        left.plot([s.diameter_um + 2.4 for s in spheroid_shots], e, "s", ms=3, alpha=0.5,
                  label="spheroids, full fit")
    for ax in (left, right):
        ax.axhline(0.0, color="k", lw=0.6)
        for sign in (1, -1):
            ax.axhline(sign * targets.SIZE_SPHERE_MEAN_ABS_PCT, color="r", ls="--", lw=0.8)
        ax.set_ylabel("volume error, %")
    left.set_xlabel("droplet diameter, µm")
    right.set_xlabel("mirror view's blur σ, px")
    left.set_title("spheres (and spheroids): volume error per shot")
    right.set_title("spheres: volume error against the mirror's defocus")
    left.legend(fontsize=7)
    fig.tight_layout()
    return fig
