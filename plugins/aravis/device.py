"""Opening a GenICam camera through Aravis and setting it up as the settings ask.

What the config requires (the pixel format, the trigger mode and its source and activation, a
region that holds the views, values within the camera's ranges) is checked against what the
camera offers: a camera that cannot is an error naming the setting and what the camera offers.
What is only wished for (exposure, gain, frame rate, packet size, acquisition mode on a camera
without that feature) is logged and listed in ``refused``, and the camera is used without it.
"""

from __future__ import annotations

import ipaddress
import logging
import math
from dataclasses import dataclass, field

from dropwatch.api import ViewRect

from .buffers import FORMATS

log = logging.getLogger(__name__)


@dataclass
class Setup:
    """What the camera was set to: read back from it after setting."""

    region: tuple[int, int, int, int]  # x, y, w, h, sensor px
    frame_shape: tuple[int, int]  # rows, columns of the frames handed out (full-frame coords)
    pixel_format: str
    trigger: str
    applied: dict[str, object] = field(default_factory=dict)
    refused: list[str] = field(default_factory=list)


def open_camera(aravis, glib, camera_id: str | None):
    """(ArvCamera, its device id) for ``camera_id``: an Aravis id, an IP address, a serial
    number, or None for the first camera found. ConnectionError when there is none."""
    if camera_id is not None:
        try:
            ipaddress.ip_address(camera_id)
            is_address = True
        except ValueError:
            is_address = False
        if not is_address:  # find a bare serial number among the devices Aravis discovers
            aravis.update_device_list()
            for i in range(aravis.get_n_devices()):
                if camera_id in (aravis.get_device_serial_nbr(i), aravis.get_device_address(i)):
                    camera_id = aravis.get_device_id(i)
                    break
    else:
        aravis.update_device_list()
        if aravis.get_n_devices() == 0:
            raise ConnectionError("no GenICam camera found (arv-tool-0.8 lists what Aravis "
                                  "sees)")
    try:
        camera = aravis.Camera.new(camera_id)
    except glib.GError as exc:
        raise ConnectionError(f"cannot open camera {camera_id or '(first found)'}: "
                              f"{exc.message}") from None
    # Aravis's own id form (vendor-model-serial), which camera_id also accepts
    return camera, "-".join((camera.get_vendor_name(), camera.get_model_name(),
                             camera.get_device_serial_number()))


def views_region(views: tuple[ViewRect, ...], sensor: tuple[int, int],
                 inc: tuple[int, int, int]) -> tuple[int, int, int, int]:
    """The region the views need: their rows, and the columns from 0 to their right edge,
    rounded out to the camera's increments (y offset, width, height) and kept on the sensor.
    Columns start at 0 so frames stay in full-frame coordinates without a copy (buffers.py)."""
    sw, sh = sensor
    y_inc, w_inc, h_inc = inc
    if not views:
        return 0, 0, sw, sh
    top = min(v.y_px for v in views)
    bottom = max(v.y_px + v.h_px for v in views)
    right = max(v.x_px + v.w_px for v in views)
    y = top // y_inc * y_inc
    w = min(_round_up(right, w_inc), sw)
    h = min(_round_up(bottom - y, h_inc), sh - y)
    return 0, y, w, h


def _round_up(n: int, inc: int) -> int:
    return -(-n // inc) * inc


def check_views(views, region, sensor, where: str) -> None:
    sw, sh = sensor
    x, y, w, h = region
    for v in views:
        rect = [v.x_px, v.y_px, v.w_px, v.h_px]
        if v.x_px + v.w_px > sw or v.y_px + v.h_px > sh:
            raise ValueError(f"view {v.name} {rect} extends past the {sw}×{sh} px sensor")
        if v.x_px < x or v.y_px < y or v.x_px + v.w_px > x + w or v.y_px + v.h_px > y + h:
            raise ValueError(f"view {v.name} {rect} is outside {where} {[x, y, w, h]}")


def configure(camera, aravis, glib, settings, views, name: str) -> Setup:
    """Set the camera up (acquisition stopped) and read back what it took."""
    device = camera.get_device()
    refused: list[str] = []
    applied: dict[str, object] = {}

    def call(what: str, fn, *args):
        try:
            return fn(*args)
        except glib.GError as exc:
            raise ValueError(f"{what}: the camera refused it: {exc.message}") from None

    offered = list(camera.dup_available_pixel_formats_as_strings())
    if settings.pixel_format not in offered:
        raise ValueError(f"pixel_format: {name} does not offer {settings.pixel_format}; it "
                         f"offers {', '.join(offered)}")
    call("pixel_format", camera.set_pixel_format_from_string, settings.pixel_format)

    sensor = tuple(camera.get_sensor_size())
    if settings.roi_px is not None:
        region, where = tuple(settings.roi_px), "roi_px"
        x, y, w, h = region
        if x + w > sensor[0] or y + h > sensor[1]:
            raise ValueError(f"roi_px {list(region)} extends past the {sensor[0]}×{sensor[1]} "
                             "px sensor")
    elif settings.roi == "sensor":
        region, where = (0, 0, *sensor), "the sensor"
    else:
        region = views_region(views, sensor, (camera.get_y_offset_increment(),
                                              camera.get_width_increment(),
                                              camera.get_height_increment()))
        where = "the views' region"
    check_views(views, region, sensor, where)
    call("roi", camera.set_region, *region)
    got = camera.get_region()
    got = (got.x, got.y, got.width, got.height)
    if got != region:  # the camera rounded it: fine as long as the views are still inside
        log.info("%s: asked region %s, the camera set %s", name, list(region), list(got))
        check_views(views, got, sensor, "the region the camera set")
    applied["roi_px"] = got
    x, y, w, h = got

    _trigger(device, settings, call)
    for what, fn in (("exposure_us", _exposure), ("gain_db", _gain_db),
                     ("gain_raw", _gain_raw), ("frame_rate_hz", _frame_rate),
                     ("packet_size_bytes", _packet_size)):
        if getattr(settings, what) is None:
            continue
        why = fn(camera, device, getattr(settings, what), call, applied, aravis)
        if why:
            refused.append(what)
            log.warning("%s: %s not set: %s; going on without", name, what, why)
    if device.get_feature("AcquisitionMode") is not None:
        call("AcquisitionMode", device.set_string_feature_value, "AcquisitionMode", "Continuous")
    return Setup(region=got, frame_shape=(y + h, x + w), pixel_format=settings.pixel_format,
                 trigger=settings.trigger, applied=applied, refused=refused)


def _enum_values(device, feature: str) -> list[str]:
    if device.get_feature(feature) is None:
        return []
    return list(device.dup_available_enumeration_feature_values_as_strings(feature))


def _trigger(device, settings, call) -> None:
    mode = settings.trigger
    selectors = _enum_values(device, "TriggerSelector")
    if mode == "free_run":
        for selector in selectors or [None]:
            if selector:
                device.set_string_feature_value("TriggerSelector", selector)
            if device.get_feature("TriggerMode") is not None:
                call("trigger", device.set_string_feature_value, "TriggerMode", "Off")
        return
    if "FrameStart" not in selectors or not _enum_values(device, "TriggerMode"):
        raise ValueError(f"trigger: {mode} needs TriggerSelector=FrameStart and TriggerMode; "
                         f"the camera offers TriggerSelector {selectors or 'none'}")
    for selector in selectors:  # only FrameStart triggers: another selector on would gate it
        if selector != "FrameStart":
            device.set_string_feature_value("TriggerSelector", selector)
            call("trigger", device.set_string_feature_value, "TriggerMode", "Off")
    device.set_string_feature_value("TriggerSelector", "FrameStart")
    sources = _enum_values(device, "TriggerSource")
    source = "Software" if mode == "software" else settings.trigger_line
    if source not in sources:
        setting = "trigger: software needs TriggerSource Software" if mode == "software" else \
            f"trigger_line: {source} is not a TriggerSource of the camera"
        raise ValueError(f"{setting}; it offers {', '.join(sources) or 'none'}")
    call("trigger_line", device.set_string_feature_value, "TriggerSource", source)
    if mode == "hardware":
        edges = _enum_values(device, "TriggerActivation")
        if settings.trigger_activation not in edges:
            raise ValueError(f"trigger_activation: the camera does not offer "
                             f"{settings.trigger_activation}; it offers "
                             f"{', '.join(edges) or 'none'}")
        call("trigger_activation", device.set_string_feature_value, "TriggerActivation",
             settings.trigger_activation)
    call("trigger", device.set_string_feature_value, "TriggerMode", "On")


def _in_bounds(what: str, value: float, bounds, unit: str) -> None:
    lo, hi = bounds.min, bounds.max
    if not lo <= value <= hi:
        raise ValueError(f"{what}: {value:g} is outside the camera's range {lo:g}–{hi:g} {unit}")


def _exposure(camera, device, value, call, applied, aravis):
    if not camera.is_exposure_time_available():
        return "the camera has no ExposureTime feature"
    if camera.is_exposure_auto_available():
        call("exposure_us", device.set_string_feature_value, "ExposureAuto", "Off")
    _in_bounds("exposure_us", value, camera.get_exposure_time_bounds(), "µs")
    call("exposure_us", camera.set_exposure_time, value)
    applied["exposure_us"] = camera.get_exposure_time()


def _gain_db(camera, device, value, call, applied, aravis):
    node = device.get_feature("Gain")
    if not isinstance(node, aravis.GcFloat):  # no float Gain (SFNC: dB); GainRaw is not dB
        raw = " (it has GainRaw: use gain_raw)" if device.get_feature("GainRaw") else ""
        return f"the camera has no Gain feature in dB{raw}"
    if camera.is_gain_auto_available():
        call("gain_db", device.set_string_feature_value, "GainAuto", "Off")
    _in_bounds("gain_db", value, camera.get_gain_bounds(), "dB")
    call("gain_db", device.set_float_feature_value, "Gain", value)
    applied["gain_db"] = device.get_float_feature_value("Gain")


def _gain_raw(camera, device, value, call, applied, aravis):
    if device.get_feature("GainRaw") is None:
        return "the camera has no GainRaw feature (use gain_db)"
    _in_bounds("gain_raw", value, device.get_integer_feature_bounds("GainRaw"), "")
    call("gain_raw", device.set_integer_feature_value, "GainRaw", value)
    applied["gain_raw"] = device.get_integer_feature_value("GainRaw")


def _frame_rate(camera, device, value, call, applied, aravis):
    if not camera.is_frame_rate_available():
        return "the camera has no AcquisitionFrameRate feature"
    _in_bounds("frame_rate_hz", value, camera.get_frame_rate_bounds(), "Hz")
    call("frame_rate_hz", camera.set_frame_rate, value)
    applied["frame_rate_hz"] = camera.get_frame_rate()


def _packet_size(camera, device, value, call, applied, aravis):
    if not camera.is_gv_device():
        return "not a GigE Vision camera"
    call("packet_size_bytes", camera.gv_set_packet_size, value)
    applied["packet_size_bytes"] = camera.gv_get_packet_size()


def pixel_bytes(fmt: str) -> int:
    dtype, channels, _ = FORMATS[fmt]
    return int(math.prod((dtype(0).itemsize, channels)))
