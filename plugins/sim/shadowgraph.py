"""Real-looking backlit shadowgraphs: one frame of a droplet as a real drop watcher images it.

The rig simulator (:mod:`.render`) draws what the geometry needs; this draws what breaks
detectors on real frames: the nozzle plate and its meniscus, a ligament, satellites of several
sizes (touching or not), vignetting that falls to black at a corner, the bright lensing spot a
transparent droplet focuses the backlight into (saturated), JPEG blocks, 8- to 16-bit sensors.

Pure: :func:`render_shadowgraph` maps a :class:`Shadowgraph` and a seed to an image and its
truth. The frame is built as transmission × backlight, every object antialiased by 4× sampling
on its own patch, then blurred by the lens, shot and read noise added and quantised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

SAMPLES = 4  # sub-samples per pixel and axis for each object's outline


@dataclass(frozen=True)
class Satellite:
    """A satellite droplet ``dv_px`` behind (above) the main droplet's centre and ``du_px``
    aside, of ``diameter_px``."""

    dv_px: float
    diameter_px: float
    du_px: float = 0.0


@dataclass(frozen=True)
class Shadowgraph:
    """One frame's scene, in pixels of the frame. The droplet flies down (+v) from the nozzle
    plate, which lies along the top of the frame."""

    width_px: int = 640
    height_px: int = 480
    u_px: float = 320.0  # the main droplet's centre
    v_px: float = 260.0
    diameter_px: float = 60.0
    droplet_transmission: float = 0.08  # what the rim of the droplet lets through
    spot_fraction: float = 0.22  # lensing spot diameter / droplet diameter (0: none)
    spot_gain: float = 1.6  # lensing spot brightness × backlight (above 1/backlight: saturates)
    plate_px: float = 0.0  # nozzle plate height at the top of the frame (0: out of view)
    meniscus_px: float = 0.0  # depth of the meniscus bulging from the orifice below the plate
    ligament_px: float = 0.0  # length of the ligament from the droplet's top toward the nozzle
    ligament_width_px: float = 0.0
    satellites: tuple[Satellite, ...] = ()
    backlight_grey: float = 210.0  # at the vignetting's centre, 8-bit scale
    vignetting: float = 0.3  # fall-off at the frame's corners (1: black there)
    vignetting_centre: tuple[float, float] = (0.5, 0.5)  # as fractions of width, height
    blur_sigma_px: float = 1.2
    bit_depth: int = 8
    full_well_e: float = 12000.0  # electrons at the top code
    read_noise_e: float = 15.0
    jpeg_quality: int = 0  # 0: no JPEG; else encode and decode at this quality
    colour: bool = False  # three equal channels, as a colour JPEG of a mono sensor gives


@dataclass(frozen=True)
class ShadowgraphTruth:
    centre_px: tuple[float, float]
    diameter_px: float
    satellites_px: tuple[tuple[float, float, float], ...] = field(default=())  # u, v, diameter


def _stamp(mask: np.ndarray, value: float, u0: int, v0: int, inside) -> None:
    """Set ``mask`` to ``value`` where ``inside(x, y)`` (full-frame px, sub-sampled) holds, as
    the fraction of each pixel covered, over the box [u0, u0+w) × [v0, v0+h) of ``mask``."""
    h, w = mask.shape
    offs = (np.arange(SAMPLES) + 0.5) / SAMPLES - 0.5
    ys = (np.arange(h)[:, None] + offs).reshape(-1) + v0
    xs = (np.arange(w)[:, None] + offs).reshape(-1) + u0
    cover = inside(xs[None, :], ys[:, None]).astype(np.float32)
    cover = cover.reshape(h, SAMPLES, w, SAMPLES).mean(axis=(1, 3))
    mask[...] = mask * (1 - cover) + value * cover


def _paint(t: np.ndarray, value: float, box: tuple[float, float, float, float], inside) -> None:
    """Paint transmission ``value`` over the part of ``t`` in box (u0, v0, u1, v1)."""
    h, w = t.shape
    u0, v0 = max(0, int(math.floor(box[0])) - 1), max(0, int(math.floor(box[1])) - 1)
    u1, v1 = min(w, int(math.ceil(box[2])) + 2), min(h, int(math.ceil(box[3])) + 2)
    if u0 < u1 and v0 < v1:
        _stamp(t[v0:v1, u0:u1], value, u0, v0, inside)


def _disk(u: float, v: float, r: float):
    return (u - r, v - r, u + r, v + r), lambda x, y: (x - u) ** 2 + (y - v) ** 2 <= r * r


def transmission(scene: Shadowgraph) -> np.ndarray:
    """The fraction of the backlight reaching each pixel (above 1 in the lensing spot)."""
    s = scene
    t = np.ones((s.height_px, s.width_px), np.float32)
    dark = s.droplet_transmission
    r = s.diameter_px / 2
    top = s.v_px - r
    if s.plate_px > 0:
        _paint(t, 0.03, (0, 0, s.width_px, s.plate_px), lambda x, y: y + 0 * x <= s.plate_px)
        if s.meniscus_px > 0:  # a half-ellipse bulging from the orifice, as wide as the droplet
            a, b, c = 0.55 * s.diameter_px, s.meniscus_px, s.plate_px
            _paint(t, dark, (s.u_px - a, c - 1, s.u_px + a, c + b),
                   lambda x, y: ((x - s.u_px) / a) ** 2 + ((y - c) / b) ** 2 <= 1)
    if s.ligament_px > 0:  # tapering from the droplet to half its width at the far end
        half, length = s.ligament_width_px / 2, s.ligament_px
        end = top - length

        def in_ligament(x, y):
            f = np.clip((top + 0.3 * r - y) / (length + 0.3 * r), 0, 1)
            return (y >= end) & (y <= top + 0.3 * r) & (np.abs(x - s.u_px) <= half * (1 - f / 2))
        _paint(t, dark, (s.u_px - half, end, s.u_px + half, top + 0.3 * r), in_ligament)
    for sat in s.satellites:
        box, inside = _disk(s.u_px + sat.du_px, s.v_px - sat.dv_px, sat.diameter_px / 2)
        _paint(t, dark, box, inside)
    box, inside = _disk(s.u_px, s.v_px, r)
    _paint(t, dark, box, inside)
    if s.spot_fraction > 0:
        box, inside = _disk(s.u_px, s.v_px, r * s.spot_fraction)
        _paint(t, s.spot_gain, box, inside)
    return t


def backlight(scene: Shadowgraph) -> np.ndarray:
    """The backlight in 8-bit grey, vignetted: 1 − k·ρ² from the vignetting centre, where ρ is 1
    at the frame corner furthest from it, clipped at black."""
    s = scene
    h, w = s.height_px, s.width_px
    cu, cv = s.vignetting_centre[0] * (w - 1), s.vignetting_centre[1] * (h - 1)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    far2 = max((x - cu) ** 2 + (y - cv) ** 2 for x in (0, w - 1) for y in (0, h - 1))
    rho2 = ((xx - cu) ** 2 + (yy - cv) ** 2) / far2
    return s.backlight_grey * np.clip(1 - s.vignetting * rho2, 0, None)


def render_shadowgraph(scene: Shadowgraph, seed: int = 0) -> tuple[np.ndarray, ShadowgraphTruth]:
    """The frame (2-D uint8/uint16, or 3 equal channels when ``colour``) and its truth."""
    s = scene
    rng = np.random.default_rng(seed)
    grey = backlight(s) * transmission(s)
    if s.blur_sigma_px > 0:
        grey = cv2.GaussianBlur(grey, (0, 0), s.blur_sigma_px, borderType=cv2.BORDER_REPLICATE)
    e_per_grey = s.full_well_e / 255.0
    electrons = np.maximum(grey * e_per_grey, 0)
    electrons = electrons + np.sqrt(electrons + s.read_noise_e ** 2) * rng.standard_normal(
        electrons.shape).astype(np.float32)
    top = (1 << s.bit_depth) - 1
    code = np.clip(np.rint(electrons / s.full_well_e * top + 2 * top / 255), 0, top)
    image = code.astype(np.uint8 if s.bit_depth == 8 else np.uint16)
    if s.jpeg_quality:
        if s.bit_depth != 8:
            raise ValueError("JPEG frames are 8-bit")
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, s.jpeg_quality])
        image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    if s.colour:
        image = np.repeat(image[:, :, None], 3, axis=2)
    sats = tuple((s.u_px + t.du_px, s.v_px - t.dv_px, t.diameter_px) for t in s.satellites)
    return image, ShadowgraphTruth((s.u_px, s.v_px), s.diameter_px, sats)
