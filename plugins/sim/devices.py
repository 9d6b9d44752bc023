"""The simulated stage, strobe and camera: thin role objects over the shared :mod:`.world`."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from dropwatch.api import (CorrectionCommand, CorrectionSpec, Frame, OffsetReading, RigContext,
                           TruthKey, units)

from . import crlb
from .flight import (DropletSample, FlightModel, position_at, sample_droplet,
                     sphere_diameter_um)
from .optics import VIEWS, CatadioptricRig, design_rig, view_centre_px
from .render import Capillary, Disk, Ligament, Look, Renderer, ViewContent
from .settings import SimCameraSettings, SimPrinterSettings, SimStageSettings, SimStrobeSettings
from .world import world_for

NOZZLE_AXIS_PROBE_UM = 1000.0  # a point this far up the capillary gives its image direction


class SimStage:
    """Reports the commanded position; the nozzle really sits at ``world.stage.actual_um``."""

    def __init__(self, settings: SimStageSettings, context: RigContext) -> None:
        self.world = world_for(context)
        self.world.stage.configure(
            backlash_um=settings.backlash_um, error_sigma_um=settings.position_error_um,
            travel_um=settings.travel_um, settle_time_s=settings.settle_time_s,
            start_um=settings.start_um)

    def move_to(self, x_um: float, y_um: float, z_um: float) -> None:
        self.world.stage.move((x_um, y_um, z_um), self.world.rng_stage)

    def wait_settled(self, timeout_s: float) -> None:
        stage = self.world.stage
        remaining = stage.settle_time_s - (time.monotonic() - stage.move_started_s)
        if remaining <= 0:
            return
        if remaining > timeout_s:
            time.sleep(max(0.0, timeout_s))
            raise TimeoutError(f"sim stage still settling after {timeout_s} s "
                               f"(settle_time_s={stage.settle_time_s})")
        time.sleep(remaining)

    def position_um(self) -> tuple[float, float, float]:
        x, y, z = self.world.stage.commanded_um
        return float(x), float(y), float(z)

    def close(self) -> None:
        pass


class SimStrobe:
    """Jets one simulated droplet per ``arm``/``fire`` and queues its flash for the camera."""

    def __init__(self, settings: SimStrobeSettings, context: RigContext) -> None:
        self.settings = settings
        self.world = world_for(context)
        fields = set(FlightModel.__dataclass_fields__)
        self.world.flight = FlightModel(**{k: v for k, v in settings.model_dump().items()
                                           if k in fields})

    def set_timing(self, delay_us: float, pulse_width_us: float) -> None:
        for name, value, limit in (("delay_us", delay_us, self.settings.max_delay_us),
                                   ("pulse_width_us", pulse_width_us,
                                    self.settings.max_pulse_width_us)):
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"sim strobe: {name} must be a finite number ≥ 0, "
                                 f"got {value!r}")
            if value > limit:
                raise ValueError(f"sim strobe: {name}={value} exceeds the controller's "
                                 f"maximum {limit}")
        self.world.timing = (float(delay_us), float(pulse_width_us))

    def set_drive_voltage_V(self, drive_voltage_V: float) -> None:
        """Change the piezo drive voltage from the next jet on (for voltage sweeps)."""
        if not math.isfinite(drive_voltage_V):
            raise ValueError(f"sim strobe: drive voltage must be finite, got {drive_voltage_V!r}")
        self.world.flight = dataclasses.replace(self.world.flight,
                                                drive_voltage_V=float(drive_voltage_V))

    def drive_voltage_V(self) -> float:
        """The drive voltage the next jet is made at (a drive step not counted)."""
        return float(self.world.flight.drive_voltage_V)

    def arm(self) -> None:
        self.world.jet()

    def fire(self) -> None:
        self.world.jet()

    def flash_count(self) -> int:
        """Flashes so far: one per jet, as the controller's COUNT."""
        return self.world.droplets_jetted

    def close(self) -> None:
        pass


class SimPrinter:
    """The simulated printer's controller as a correction target: a correction moves the head
    (the world's head offset) by its step and changes the drive voltage, as a real printer
    applies a relative work-offset step and a driver setting; every other event is accepted
    and ignored. Its offset can be read back exactly, so the core never applies a step twice
    (a step in doubt is read back before it is sent again)."""

    def __init__(self, settings: SimPrinterSettings, context: RigContext) -> None:
        self.settings = settings
        self.world = world_for(context)
        self.corrections = 0
        self.correction_spec = (CorrectionSpec(mode="relative", head=True, drive=True,
                                               max_step_um=1e6, max_offset_um=1e6,
                                               max_drive_step_V=1e6, max_drive_offset_V=1e6)
                                if settings.apply_corrections else None)

    def deliver(self, event) -> None:
        pass  # the simulated controller only takes corrections

    def apply_correction(self, command: CorrectionCommand) -> None:
        self.world.head_offset_um = self.world.head_offset_um + np.array(command.step_um)
        if command.changes_drive:
            self.world.flight = dataclasses.replace(
                self.world.flight,
                drive_voltage_V=self.world.flight.drive_voltage_V + command.d_drive_V)
        self.corrections += 1

    def read_offset(self) -> OffsetReading:
        return OffsetReading(tuple(map(float, self.world.head_offset_um)), 0.0)

    def close(self) -> None:
        pass


class SimCamera:
    """Renders each queued flash: one new droplet at the stage's actual position."""

    def __init__(self, settings: SimCameraSettings, context: RigContext) -> None:
        self.settings = settings
        self.world = world_for(context)
        rects = {v.name: v for v in context.views}
        missing = [v for v in VIEWS if v not in rects]
        if missing:
            raise ValueError(f"sim camera needs views named {VIEWS}; missing {missing}")
        s = settings
        self.rig: CatadioptricRig = design_rig(
            width_px=s.width_px, height_px=s.height_px, um_per_px=s.um_per_px,
            working_distance_um=float(units.mm_to_um(s.working_distance_mm)),
            aperture_um=float(units.mm_to_um(s.aperture_mm)), aim_um=s.aim_um,
            real_target_px=view_centre_px(*_xywh(rects["real"])),
            mirror_target_px=view_centre_px(*_xywh(rects["mirror"])),
            mirror_angle_deg=s.mirror_angle_deg, mirror_tilt_deg=s.mirror_tilt_deg,
            mirror_yaw_error_deg=s.mirror_yaw_error_deg, camera_roll_deg=s.camera_roll_deg,
            focus_offset_um=s.focus_offset_um, psf_sigma_px=s.psf_sigma_px,
            mirror_distance_um=s.mirror_distance_um,
            distortion_corner_px=s.distortion_corner_px)
        self.world.rig = self.rig
        look = Look(width_px=s.width_px, height_px=s.height_px, bit_depth=s.bit_depth,
                    polarity=context.polarity, background_grey=s.background_grey,
                    ground_grey=s.ground_grey, droplet_contrast=s.droplet_contrast,
                    nozzle_contrast=s.nozzle_contrast, nozzle_glint=s.nozzle_glint,
                    vignetting=s.vignetting, ambient_grey=s.ambient_light * s.background_grey,
                    full_well_e=s.full_well_e, read_noise_e=s.read_noise_e,
                    black_level_grey=s.black_level_grey)
        self.renderer = Renderer(look, context.views,
                                 gains={"real": 1.0, "mirror": s.mirror_reflectance})
        self._index = 0
        self._exposures = 0  # Frame.exposure_count: the camera's own count, like a frame id
        self._closed = False

    def centres_px(self, point_um) -> dict[str, tuple[float, float]]:
        """Exact observed image centres of a world point (µm) in both views, full-frame pixels:
        distort(project(X)), as ``Frame.truth["centres_px"]`` and the rendered disks."""
        return self.rig.centres_px(point_um)

    def droplet_scene(self, point_um, *, delay_us: float = 550.0, pulse_width_us: float = 1.0,
                      nozzle_um=None, volume_pl: float | None = None,
                      aspect: float | None = None) -> list[ViewContent]:
        """The noiseless scene ``grab`` would render with a droplet at ``point_um`` at mid-flash:
        the strobe's droplet volume (or ``volume_pl``) and aspect at that delay (or ``aspect``,
        vertical ÷ horizontal semi-axis, volume kept) and velocity, no satellites, no ligament,
        smeared over ``pulse_width_us``, the nozzle at ``nozzle_um`` (by default where the
        droplet left it ``delay_us`` + half the pulse earlier). Render it with
        ``self.renderer``; ``droplet_truth`` gives the same droplet's size truth."""
        return self._chosen_droplet(point_um, delay_us, pulse_width_us, nozzle_um, volume_pl,
                                    aspect)[0]

    def droplet_truth(self, point_um, *, delay_us: float = 550.0, pulse_width_us: float = 1.0,
                      nozzle_um=None, volume_pl: float | None = None,
                      aspect: float | None = None) -> dict:
        """``Frame.truth`` of the :meth:`droplet_scene` with the same arguments."""
        return self._chosen_droplet(point_um, delay_us, pulse_width_us, nozzle_um, volume_pl,
                                    aspect)[1]

    def _chosen_droplet(self, point_um, delay_us, pulse_width_us, nozzle_um, volume_pl, aspect):
        flight = self.world.flight
        if volume_pl is not None and not (math.isfinite(volume_pl) and volume_pl > 0):
            raise ValueError(f"sim camera: volume_pl must be a finite number > 0, "
                             f"got {volume_pl!r}")
        if aspect is not None and not (math.isfinite(aspect) and aspect > 0):
            raise ValueError(f"sim camera: aspect must be a finite number > 0, got {aspect!r}")
        velocity = flight.velocity_m_s()
        point = np.asarray(point_um, dtype=float)
        nozzle = self._nozzle_for(point, delay_us, pulse_width_us, nozzle_um)
        half_sweep = position_at(np.zeros(3), velocity, pulse_width_us / 2.0)
        diameter = (flight.diameter_at_um() if volume_pl is None
                    else sphere_diameter_um(volume_pl))
        droplet = DropletSample(
            number=0, present=True, delay_us=float(delay_us), velocity_m_s=velocity,
            position_um=point, start_um=point - half_sweep, end_um=point + half_sweep,
            diameter_um=diameter, satellites_um=(),
            satellite_diameter_um=flight.satellite_diameter_at_um(),
            aspect=(flight.aspect_at(delay_us + pulse_width_us / 2.0) if aspect is None
                    else float(aspect)),
            break_off_us=flight.break_off_us if flight.breaks_off else None)
        return self._scene(nozzle, droplet)

    def _nozzle_for(self, point: np.ndarray, delay_us: float, pulse_width_us: float,
                    nozzle_um) -> np.ndarray:
        if nozzle_um is not None:
            return np.asarray(nozzle_um, dtype=float)
        velocity = self.world.flight.velocity_m_s()
        return point - position_at(np.zeros(3), velocity, delay_us + pulse_width_us / 2.0)

    def position_crlb(self, point_um, *, delay_us: float = 550.0, pulse_width_us: float = 1.0,
                      nozzle_um=None) -> dict:
        """Cramér–Rao lower bound of the droplet's position from one frame of this camera, at
        its sensor noise (see :mod:`.crlb` for the noise model and the approximation).

        The scene is :meth:`droplet_scene` (same arguments), the nozzle held fixed while the
        droplet moves. Returns :func:`.crlb.position_crlb`'s dict: ``sigma_um`` (σ_X, σ_Y, σ_Z,
        µm) and ``cov_um2`` (3×3) of the 3-D position; ``views[view]["sigma_px"]`` (σ_u, σ_v,
        px) of the droplet's image centre in each view, to compare a detector's centroid
        scatter with; ``sigma_um_geometric``, the per-view bounds propagated through the
        projections (a cross-check).
        """
        point = np.asarray(point_um, dtype=float)
        nozzle = self._nozzle_for(point, delay_us, pulse_width_us, nozzle_um)

        def scene_at(p):
            return self.droplet_scene(p, delay_us=delay_us, pulse_width_us=pulse_width_us,
                                      nozzle_um=nozzle)

        return crlb.position_crlb(self.renderer, scene_at, point, rig=self.rig)

    def grab(self, timeout_s: float) -> Frame:
        if self._closed:
            raise RuntimeError("sim camera is closed")
        flash = self.world.next_flash()
        if flash is None:
            # The sim knows no flash is coming, so it does not sit out the timeout.
            raise TimeoutError("sim camera: no strobe flash to expose (call strobe.arm() or "
                               "fire() before grab)")
        number = flash.droplet_number
        if number == self.settings.drop_frame_at_droplet:  # the trigger never reached it
            raise TimeoutError(f"sim camera: no exposure of droplet {number}'s flash (missed "
                               "trigger, drop_frame_at_droplet)")
        # A doubled trigger makes two exposures of one flash; the camera hands over the newer.
        self._exposures += 2 if number == self.settings.double_frame_at_droplet else 1
        nozzle = self.world.stage.actual_um + self.world.head_offset_um
        droplet = sample_droplet(self.world.flight, nozzle, flash.delay_us,
                                 flash.pulse_width_us, flash.droplet_number,
                                 self.world.rng_flight)
        contents, truth = self._scene(nozzle, droplet)
        image = self.renderer.render(contents, self.world.rng_noise)
        image.flags.writeable = False
        truth["stage_commanded_um"] = _t3(self.world.stage.commanded_um)
        frame = Frame(image=image, index=self._index, t_s=time.monotonic(),
                      delay_us=flash.delay_us, stage_um=None, source="sim", truth=truth,
                      exposure_count=self._exposures)
        self._index += 1
        return frame

    def _scene(self, nozzle: np.ndarray, droplet: DropletSample):
        """The view contents and the truth of one flash. Every image position goes through the
        lens distortion (``rig.image_px``). The droplet and satellites are small, so each is
        drawn as the image of its spheroid under the first-order map at its centre: the
        pinhole's Jacobian (the local scale and the obliquity off the axis) times the lens's
        (:meth:`CatadioptricRig.image_jacobian`); what that neglects is second order in
        size / distance (a few 1e-6 of the area, tests/plugins/sim/test_sim_size.py). The
        capillary is drawn straight, through its distorted tip along the distorted direction
        at the tip, where a detector looks at it."""
        s, rig = self.settings, self.rig
        contents, centres, diameters, sigmas, tips, areas, extents = [], {}, {}, {}, {}, {}, {}
        half_width_um, half_height_um = droplet.semi_axes_um()
        _, ligament_um = droplet.ligament_um(nozzle)
        for view in VIEWS:
            cam = rig.camera(view)
            tip_ideal = cam.project(nozzle)
            up_ideal = cam.project(nozzle + np.array([0.0, 0.0, NOZZLE_AXIS_PROBE_UM]))
            tip_uv = rig.distort(tip_ideal)
            # The lens's Jacobian at the tip turns the pinhole axis into the distorted one (and
            # is exactly the identity without distortion, so that image is unchanged).
            up_dir = rig.distortion_jacobian(tip_ideal) @ (up_ideal - tip_ideal)
            axis = up_dir / np.linalg.norm(up_dir)
            capillary = Capillary(
                tip_u_px=float(tip_uv[0]), tip_v_px=float(tip_uv[1]),
                axis=(float(axis[0]), float(axis[1])),
                tip_width_px=s.nozzle_od_um * rig.scale_px_per_um(view, nozzle),
                widening=2.0 * math.tan(math.radians(s.nozzle_taper_deg)),
                sigma_px=rig.blur_sigma_px(view, nozzle))
            centre = rig.image_px(view, droplet.position_um)
            smear = rig.image_px(view, droplet.end_um) - rig.image_px(view, droplet.start_um)
            diameter = droplet.diameter_um * rig.scale_px_per_um(view, droplet.position_um)
            sigma = rig.blur_sigma_px(view, droplet.position_um)
            disks = []
            if droplet.present:
                tail = None
                if ligament_um > 0:
                    # Down to the droplet's centre: the part inside it is hidden by the union.
                    width = droplet.ligament_diameter_um
                    tail = Ligament(float(tip_uv[0]), float(tip_uv[1]), float(centre[0]),
                                    float(centre[1]),
                                    width * rig.scale_px_per_um(view, nozzle),
                                    width * rig.scale_px_per_um(view, droplet.position_um))
                head = _body_disk(rig, view, droplet.position_um, centre, half_width_um,
                                  half_height_um, sigma, smear, tail)
                disks.append(head)
                areas[view], extents[view] = head.area_px2, head.extent_px
                r_sat = droplet.satellite_diameter_um / 2.0
                sat_smear = smear * droplet.satellite_smear_ratio
                for sat in droplet.satellites_um:
                    disks.append(_body_disk(rig, view, sat, rig.image_px(view, sat), r_sat, r_sat,
                                            rig.blur_sigma_px(view, sat), sat_smear))
            contents.append(ViewContent(view, tuple(disks), (capillary,)))
            centres[view] = (float(centre[0]), float(centre[1]))
            diameters[view] = float(diameter)
            sigmas[view] = float(sigma)
            tips[view] = (float(tip_uv[0]), float(tip_uv[1]))
        truth = {  # Frame.truth: the core's keys (TruthKey), then this simulator's own
            TruthKey.DROPLET_UM: _t3(droplet.position_um),
            TruthKey.STAGE_UM: _t3(nozzle),
            TruthKey.PRESENT: bool(droplet.present),
            TruthKey.CENTRES_PX: centres,
            TruthKey.DIAMETER_PX: diameters,
            TruthKey.SATELLITES: len(droplet.satellites_um),
            TruthKey.DROPLET_NUMBER: int(droplet.number),
            "blur_sigma_px": sigmas,
            "satellites_um": [_t3(p) for p in droplet.satellites_um],
            "nozzle_tip_px": tips,
            "velocity_m_s": _t3(droplet.velocity_m_s),
            "delay_us": float(droplet.delay_us),
            # Size and formation (issue 16): the head droplet (merged satellites included; the
            # ligament's liquid is not its volume), its equivalent sphere, its shape, and the
            # area and full width × height (u, v) of its outline in each view, px.
            "volume_pl": float(droplet.volume_pl) if droplet.present else 0.0,
            "diameter_um": float(droplet.diameter_um) if droplet.present else 0.0,
            "aspect": float(droplet.aspect),
            "semi_axes_um": (float(half_width_um), float(half_height_um)),
            "droplet_area_px": areas,
            "droplet_extent_px": extents,
            "satellite_volumes_pl": [float(v) for v in droplet.satellite_volumes_pl],
            "attached": bool(droplet.attached),
            "ligament_length_um": float(ligament_um),
            "break_off_us": droplet.break_off_us,
        }
        return contents, truth

    def close(self) -> None:
        self._closed = True


def _body_disk(rig: CatadioptricRig, view: str, point_um, centre_px, half_width_um: float,
               half_height_um: float, sigma_px: float, smear_px, tail=None) -> Disk:
    """The image of a spheroid (horizontal semi-axis ``half_width_um``, vertical axis
    ``half_height_um``) at ``point_um``: the ellipse J·diag(a, a, c)·(unit ball), J the view's
    observed-image Jacobian there. Its radius is that of the circle of equal area, its shape
    the unimodular rest."""
    jm = rig.image_jacobian(view, point_um) * np.array([half_width_um, half_width_um,
                                                        half_height_um])
    (s00, s01), (_, s11) = (jm @ jm.T).tolist()
    det = s00 * s11 - s01 * s01
    if not det > 0.0:  # nothing to draw (a zero size)
        return Disk(float(centre_px[0]), float(centre_px[1]), 0.0, sigma_px)
    # The symmetric square root of the 2×2 Σ = J·M²·Jᵀ: (Σ + √det·I)/√(tr + 2√det).
    root_det = math.sqrt(det)
    norm = math.sqrt(s00 + s11 + 2.0 * root_det)
    radius = math.sqrt(root_det)  # √|det √Σ|
    k = 1.0 / (norm * radius)
    return Disk(float(centre_px[0]), float(centre_px[1]), radius, sigma_px,
                (float(smear_px[0]), float(smear_px[1])),
                shape=(((s00 + root_det) * k, s01 * k), (s01 * k, (s11 + root_det) * k)),
                tail=tail)


def _xywh(rect) -> tuple[int, int, int, int]:
    return rect.x_px, rect.y_px, rect.w_px, rect.h_px


def _t3(v) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])
