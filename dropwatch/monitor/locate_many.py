"""From a frame of many droplets to one located droplet per fired nozzle.

Several nozzles jet at once: the detector finds every droplet in each view
(:func:`detect_all_views`, guarded as :func:`dropwatch.monitor.locate.detect_views` is), the
two views' droplets are paired through the calibration with the fired nozzles as the prior
(:mod:`dropwatch.geometry.correspondence`), and each located droplet is attributed to its
nozzle by tracing it back to the nozzle plate (:mod:`dropwatch.head.attribution`).
:func:`locate_all` returns exactly one :class:`~dropwatch.types.Droplet` per fired nozzle, in
the order fired: ``ok`` (located and attributed), ``missing`` (nothing traced back to it),
``ambiguous`` (its droplet cannot be told from another's without a guess) or ``undetected``
(its view results say why: a detector fault, a droplet cut by the view's border or seen in one
view only); the located droplets that trace to no fired nozzle are the strays. Pure apart
from calling the detector.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dropwatch.geometry.correspondence import DEFAULT_GATE_PX, NozzlePrior, correspond
from dropwatch.head.attribution import RADIUS_PITCH_FRACTION, claims
from dropwatch.monitor.locate import detect_views
from dropwatch.nozzles import HeadLayout
from dropwatch.types import (DetectStatus, Droplet, DropletStatus, Frame, Polarity, ViewRect,
                             ViewResult)

VIEW_NAMES = ("real", "mirror")
FLIGHT_PROBE_UM = 1000.0  # a point this far along the flight gives its image direction


@dataclass(frozen=True)
class FrameDroplets:
    """One frame of a head: a droplet per fired nozzle (in the order fired, each with its
    ``nozzle`` id), the located droplets that came from no fired nozzle (``nozzle`` ""), and
    one line per ambiguity, naming the nozzles and why."""

    droplets: tuple[Droplet, ...]
    strays: tuple[Droplet, ...] = ()
    ambiguities: tuple[str, ...] = ()


def detect_all_views(detector, image: np.ndarray, views: Sequence[ViewRect],
                     polarity: Polarity) -> list[list[ViewResult]]:
    """Every droplet in each view: the detector's ``detect_all`` when it has one, else its
    ``detect`` (an ``ok`` result as a one-element list, ``none`` as an empty one, any other as
    a one-element list that says why). An exception or a malformed answer becomes one
    ``error`` result per view, never a raise."""
    detect_all = getattr(detector, "detect_all", None)
    if detect_all is None:
        return [[] if r.status is DetectStatus.NONE else [r]
                for r in detect_views(detector, image, views, polarity)]
    try:
        out = [list(results) for results in detect_all(image, views, polarity)]
    except Exception as exc:  # a detector fault is one frame's problem, not the run's
        message = f"{type(exc).__name__}: {exc}"
        return [[ViewResult(v.name, DetectStatus.ERROR, message=message)] for v in views]
    if len(out) != len(views) or not all(isinstance(r, ViewResult) and r.view == v.name
                                         for v, rs in zip(views, out) for r in rs):
        return [[ViewResult(v.name, DetectStatus.ERROR,
                            message=f"detect_all returned {len(out)} lists for {len(views)} "
                                    "views, or results of another view")] for v in views]
    return out


def locate_all(per_view: Sequence[Sequence[ViewResult]], pair, layout: HeadLayout,
               reference_um, fired: Sequence[str], *, cycle: int, frame: Frame,
               search: str = "full", gate_px: float = DEFAULT_GATE_PX,
               radius_um: float | None = None, direction=None) -> FrameDroplets:
    """Locate the droplets of ``fired`` (nozzle ids) in one frame from every view's results
    (``per_view``: the real view's list, then the mirror view's, as :func:`detect_all_views`
    gives them for the rig's views) through the calibrated ``pair``, the head's ``layout`` with
    its reference at ``reference_um``. ``gate_px``: the epipolar gate (a pair's triangulation
    residual); ``radius_um``: how far from its nozzle a droplet may trace back (default
    :data:`~dropwatch.head.attribution.RADIUS_PITCH_FRACTION` of the head's pitch);
    ``direction``: the flight direction to trace back along (None: vertical)."""
    fired = tuple(fired)
    base = dict(cycle=cycle, frame_index=frame.index, t_s=frame.t_s, delay_us=frame.delay_us,
                search=search)
    real: list[ViewResult] = []
    mirror: list[ViewResult] = []
    sides = {"real": real, "mirror": mirror}
    errors, blockers = [], []  # detector faults; merged or border-cut droplets
    for position, results in enumerate(per_view):
        by_place = real if position == 0 else mirror
        for r in results:
            status = r.status
            if status is _OK:
                sides.get(r.view, by_place).append(r)
            elif status is _ERROR:
                errors.append(r)
            elif status is _SEVERAL or status is _EDGE:
                blockers.append(r)
    if errors:  # no view can be trusted: every fired nozzle's droplet says why
        return FrameDroplets(tuple(Droplet(status=DropletStatus.UNDETECTED, views=tuple(errors),
                                           nozzle=n, **base) for n in fired))
    prior = _prior(layout, reference_um, fired)
    nozzles_um = prior.nozzles_um
    radius = float(radius_um) if radius_um is not None else (
        RADIUS_PITCH_FRACTION * layout.pitch_um())
    corr = correspond(pair, _uv(real), _uv(mirror), nozzles_um, prior_radius_um=radius,
                      gate_px=gate_px, direction=direction, prior=prior)
    # the attribution: each pair's trace back to the plate, made by the correspondence's own
    # compiled pass (dropwatch.head.attribution.attribute's, the same nearest nozzle within
    # the radius along the same flight line), and the nozzles claimed more than once
    attributed = corr.nozzle.tolist()
    owner, several = claims(attributed, len(fired))
    lines: list[str] = []
    ambiguous: dict[int, tuple[ViewResult, ...]] = {}
    for amb in corr.ambiguities:
        views = tuple(real[i] for i in amb.real) + tuple(mirror[j] for j in amb.mirror)
        if amb.nozzles:
            lines.append(f"{', '.join(fired[k] for k in amb.nozzles)}: {amb.why}")
            for k in amb.nozzles:
                ambiguous[k] = views
        else:
            where = "; ".join(f"{r.view} ({r.u_px:.1f}, {r.v_px:.1f}) px" for r in views)
            lines.append(f"droplets of no fired nozzle at {where}: {amb.why}")
    for k, ps in sorted(several.items()):
        where = " and ".join("({:.1f}, {:.1f}, {:.1f}) µm".format(*corr.position_um[p])
                             for p in ps)
        lines.append(f"{fired[k]}: {len(ps)} droplets trace back to it, at {where}")
        ambiguous[k] = tuple(v for p in ps for v in _views(corr, real, mirror, p))
    pairs = corr.pairs.tolist()
    if corr.ambiguities or len(pairs) < len(real) or len(pairs) < len(mirror):
        # droplets of one view that nothing paired (the other view saw no partner): they hold
        # a nozzle's droplet in doubt as a merged or border-cut one does
        paired = ({i for i, _ in pairs}, {j for _, j in pairs})
        for amb in corr.ambiguities:
            paired[0].update(amb.real)
            paired[1].update(amb.mirror)
        blockers += [r for side, results in enumerate((real, mirror))
                     for i, r in enumerate(results) if i not in paired[side]]
    positions, residuals = corr.position_um.tolist(), corr.residual_px.tolist()

    template = {**_DEFAULTS, "status": DropletStatus.OK, **base}
    new = object.__new__

    def located(p: int, nozzle_id: str) -> Droplet:
        # its fields set in one write (as ViewResult does): a frame of a head makes one per
        # nozzle, and the frozen dataclass's own __init__ (one object.__setattr__ per field)
        # is a third of locate_all's time at 32 droplets
        (x, y, z), (i, j) = positions[p], pairs[p]
        d = new(Droplet)
        d.__dict__.update(template, x_um=x, y_um=y, z_um=z, residual_px=residuals[p],
                          views=(real[i], mirror[j]), nozzle=nozzle_id)
        return d

    droplets = []
    merged: dict[tuple[int, ...], list[str]] = {}  # merged blobs -> the nozzles they may hold
    for k, nozzle_id in enumerate(fired):
        p = owner[k]
        if p >= 0 and not (ambiguous and k in ambiguous):
            droplets.append(located(p, nozzle_id))
            continue
        if k in ambiguous:
            droplets.append(Droplet(status=DropletStatus.AMBIGUOUS, views=ambiguous[k],
                                    nozzle=nozzle_id, **base))
            continue
        hit = _blocking(pair, blockers, nozzles_um[k], radius, direction)
        if hit and any(r.status is DetectStatus.SEVERAL for r in hit):
            blobs = tuple(r for r in hit if r.status is DetectStatus.SEVERAL)
            merged.setdefault(tuple(id(r) for r in blobs), [blobs]).append(nozzle_id)
            droplets.append(Droplet(status=DropletStatus.AMBIGUOUS, views=hit, nozzle=nozzle_id,
                                    **base))
        elif hit:
            droplets.append(Droplet(status=DropletStatus.UNDETECTED, views=hit,
                                    nozzle=nozzle_id, **base))
        else:
            droplets.append(Droplet(status=DropletStatus.MISSING, nozzle=nozzle_id, **base))
    for blobs, *ids in merged.values():
        lines.append(f"{', '.join(ids)}: their droplets may be among several merged into one "
                     f"blob at {'; '.join(_where(r) for r in blobs)} (too close in that view); "
                     "not located")
    strays = tuple(located(p, "") for p, n in enumerate(attributed) if n < 0)
    return FrameDroplets(tuple(droplets), strays, tuple(lines))


@functools.lru_cache(maxsize=256)
def _prior_of(layout: HeadLayout, reference_um: tuple, fired: tuple) -> NozzlePrior:
    return NozzlePrior(layout.positions_um(reference_um, fired))


def _prior(layout: HeadLayout, reference_um, fired: tuple) -> NozzlePrior:
    """The fired nozzles' prior for a reference point, made once per (layout, reference,
    firing pattern): a survey steps through a few fields, the loop fires the same patterns."""
    try:
        ref = tuple(float(c) for c in reference_um)
    except TypeError:
        ref = (float(reference_um),)  # let positions_um say what is wrong with it
    return _prior_of(layout, ref, fired)


def _uv(results: Sequence[ViewResult]) -> np.ndarray:
    uv = np.empty((len(results), 2))
    uv[:, 0] = [r.u_px for r in results]
    uv[:, 1] = [r.v_px for r in results]
    return uv


_OK, _ERROR = DetectStatus.OK, DetectStatus.ERROR
_SEVERAL, _EDGE = DetectStatus.SEVERAL, DetectStatus.EDGE


def _views(corr, real, mirror, p: int) -> tuple[ViewResult, ViewResult]:
    i, j = corr.pairs[p]
    return real[int(i)], mirror[int(j)]


_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Droplet)
             if f.default is not dataclasses.MISSING}


def _where(r: ViewResult) -> str:
    return f"{r.view} ({r.u_px:.1f}, {r.v_px:.1f}) px"


def _blocking(pair, blockers: Sequence[ViewResult], nozzle_um, radius_um: float,
              direction) -> tuple[ViewResult, ...]:
    """The merged (``several``), border-cut (``edge``) or unpaired results lying on the image
    of this nozzle's flight line, within their half-size plus the nozzle's reach: where its
    droplet may be. One whose position is unknown (NaN) may hold any nozzle's droplet."""
    if not blockers:
        return ()
    d = np.array([0.0, 0.0, -1.0]) if direction is None else np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    tip = np.asarray(nozzle_um, float)
    hits = []
    for r in blockers:
        if not (math.isfinite(r.u_px) and math.isfinite(r.v_px)):
            hits.append(r)
            continue
        a, b, side = pair.project(r.view, np.stack([tip, tip + FLIGHT_PROBE_UM * d,
                                                    tip + (radius_um, radius_um, 0.0)]))
        axis = b - a
        length = math.hypot(*axis)
        if not length > 0:
            continue
        off = abs(axis[0] * (r.v_px - a[1]) - axis[1] * (r.u_px - a[0])) / length
        reach_px = float(np.max(np.abs(side - a)))
        half = 0.5 * r.diameter_px if math.isfinite(r.diameter_px) else 0.0
        if off <= half + reach_px:
            hits.append(r)
    return tuple(hits)
