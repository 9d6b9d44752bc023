"""The simulated stage, strobe and camera: thin role objects over the shared :mod:`.world`."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from dropwatch.api import (CorrectionCommand, CorrectionSpec, Frame, OffsetReading, RigContext,
                           units)

from . import crlb
from .flight import (DropletSample, FlightModel, position_at, sample_droplet,
                     sphere_diameter_um)
from .head import SimHead, nozzle_traits
from .optics import VIEWS, CatadioptricRig, design_rig, view_centre_px
from .render import Look, Renderer, ViewContent
from .scene import _t3, head_capillaries, head_scene, one_nozzle_scene
from .settings import SimCameraSettings, SimPrinterSettings, SimStageSettings, SimStrobeSettings
from .world import world_for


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


class SimHeadStrobe(SimStrobe):
    """The sim strobe driving a head of many nozzles (``context.head``): each jet fires the
    selected nozzles together, each with its own physics (:mod:`.head`)."""

    def __init__(self, settings: SimStrobeSettings, context: RigContext) -> None:
        super().__init__(settings, context)
        s = settings
        traits = nozzle_traits(
            context.head, speed_spread_m_s=s.nozzle_speed_spread_m_s,
            angle_spread_deg=s.nozzle_angle_spread_deg, volume_spread=s.nozzle_volume_spread,
            dead=s.dead_nozzles, weak=s.weak_nozzles, misdirected=s.misdirected_nozzles,
            rng=np.random.default_rng(self.world.head_seed))
        self.world.head = SimHead(context.head, traits, s.crosstalk_speed_m_s)

    def select_nozzles(self, ids) -> None:
        """The nozzles that jet together from the next ``arm``/``fire`` on (ids such as
        ``A12``); ValueError names an id the head does not have."""
        self.world.head.select(ids)

    def nozzle_truth(self) -> dict[str, dict]:
        """Each nozzle's true state, speed (m/s), trajectory angles from vertical (degrees)
        and volume (pL), jetting alone at the drive of the next jet (see
        :meth:`.head.SimHead.nozzle_truth`): what a survey should find."""
        return self.world.head.nozzle_truth(self.world.flight, self.world.droplets_jetted + 1)


def sim_strobe(settings: SimStrobeSettings, context: RigContext) -> SimStrobe:
    """The sim strobe's factory: a head's strobe when the config has a ``head`` section. The
    head's settings name its nozzles, so a rig without one refuses them (ValueError: the
    rig's one-line config error)."""
    if context.head is not None:
        return SimHeadStrobe(settings, context)
    changed = settings.head_only_settings()
    if changed:
        raise ValueError(f"{', '.join(changed)} need a head of many nozzles: add a head: "
                         "section or remove them")
    return SimStrobe(settings, context)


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
        rects = self._rects = {v.name: v for v in context.views}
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
        self._head_caps: tuple[bytes, dict] | None = None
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
        if flash.nozzles:
            contents, truth = self._head_flash(nozzle, flash)
        else:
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

    def _head_flash(self, reference_um: np.ndarray, flash) -> tuple[list[ViewContent], dict]:
        """A head's flash: one droplet from each fired nozzle, drawn in firing order from the
        flight stream, at its tip (the head's reference + its layout offset)."""
        head, world = self.world.head, self.world
        tips_um = head.layout.offsets_um + reference_um
        fired = []
        for index in flash.nozzles:
            model = head.flight_for(world.flight, index, flash.nozzles)
            droplet = sample_droplet(model, tips_um[index], flash.delay_us,
                                     flash.pulse_width_us, flash.droplet_number,
                                     world.rng_flight)
            fired.append((head.layout.nozzles[index].id, index, droplet))
        key = tips_um.tobytes()  # the tips move only with the stage: keep their capillaries
        if self._head_caps is None or self._head_caps[0] != key:
            self._head_caps = (key, head_capillaries(self.rig, self._rects, tips_um,
                                                     od_um=self.settings.nozzle_od_um,
                                                     taper_deg=self.settings.nozzle_taper_deg))
        contents, truth = head_scene(self.rig, self._head_caps[1], tips_um, fired)
        truth["head_reference_um"] = _t3(reference_um)
        return contents, truth

    def _scene(self, nozzle: np.ndarray, droplet: DropletSample):
        """The view contents and the truth of one nozzle's flash (:mod:`.scene`)."""
        return one_nozzle_scene(self.rig, nozzle, droplet, od_um=self.settings.nozzle_od_um,
                                taper_deg=self.settings.nozzle_taper_deg)

    def close(self) -> None:
        self._closed = True


def _xywh(rect) -> tuple[int, int, int, int]:
    return rect.x_px, rect.y_px, rect.w_px, rect.h_px

