"""Registration and settings of the ``aravis`` camera, and the lazy import of Aravis.

``gi`` (PyGObject) and the Aravis typelib are imported by the factory, not by this module, so
the type is listed, and a config naming it is validated, on a machine without them; building
the camera there fails with one line saying what is missing and how to install it.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from dropwatch.api import Registration, RigContext, Settings, hookimpl

from .camera import AravisCamera

PIXEL_FORMATS = ("Mono8", "Mono12", "Mono16", "BayerRG8", "BayerGB8", "BayerGR8", "BayerBG8",
                 "RGB8")
INSTALL_HINT = ("pip install 'dropwatch[aravis]' (PyGObject 3.50, which builds against Debian's "
                "libgirepository1.0-dev and libcairo2-dev) and apt install gir1.2-aravis-0.8")


class AravisUnavailable(ImportError):
    """PyGObject or the Aravis typelib is missing; the message says how to install them."""


class AravisCameraSettings(Settings):
    camera_id: str | None = Field(
        None, description="Which camera: an Aravis device id (Aravis-Fake-GV01, as "
        "arv-tool-0.8 lists them), an IP address, or a serial number; None: the first camera "
        "found.")
    roi: Literal["views", "sensor"] = Field(
        "views", description="Region the camera sends: views = the rows of the scene's views "
        "and the columns from 0 to their right edge, rounded out to the camera's increments "
        "(columns start at 0 so frames keep full-frame coordinates without a copy); sensor = "
        "the whole sensor. Ignored when roi_px is given.")
    roi_px: tuple[int, int, int, int] | None = Field(
        None, description="Explicit region [x, y, w, h], sensor px; must hold every view. An "
        "x above 0 costs one copy per frame (the frame is placed in full-frame coordinates).")
    pixel_format: Literal[PIXEL_FORMATS] = Field(  # type: ignore[valid-type]
        "Mono8", description="GenICam pixel format. Mono8/Mono12/Mono16 come back as they are "
        "(uint8; uint16 with 12 or 16 significant bits); Bayer*8 and RGB8 as 8-bit luminance "
        "(OpenCV demosaic / BT.601), one conversion per frame. Required: a camera that lacks it "
        "is an error.")
    exposure_us: float | None = Field(None, gt=0, description="Exposure time, µs (None: the "
                                      "camera's). Longer than the strobe's camera_lead_us + "
                                      "the flash.")
    gain_db: float | None = Field(None, description="Analog gain, dB, through the SFNC Gain "
                                  "feature (None: the camera's).")
    gain_raw: int | None = Field(None, description="Gain in the camera's raw units (GainRaw), "
                                 "for cameras without a dB Gain feature.")
    frame_rate_hz: float | None = Field(None, gt=0, description="Acquisition frame rate, 1/s, "
                                        "for trigger: free_run (None: the camera's).")
    trigger: Literal["hardware", "software", "free_run"] = Field(
        "hardware", description="hardware: TriggerSelector=FrameStart, TriggerMode=On, "
        "TriggerSource=trigger_line (the strobe controller's camera trigger output); software: "
        "a TriggerSoftware command per grab (bench); free_run: TriggerMode=Off, the next frame "
        "the camera sends. Required: a camera that cannot is an error.")
    trigger_line: str = Field("Line1", description="TriggerSource of trigger: hardware (Line0, "
                              "Line1, …: the camera's opto-isolated input the strobe drives).")
    trigger_activation: Literal["RisingEdge", "FallingEdge"] = Field(
        "RisingEdge", description="TriggerActivation of trigger: hardware.")
    buffers: int = Field(4, ge=2, le=64, description="Frame buffers queued to the stream.")
    packet_size_bytes: int | None = Field(
        None, ge=576, le=65536, description="GigE Vision stream packet size (None: the "
        "camera's); 8000+ needs jumbo frames on the link.")
    reconnect_max_s: float = Field(5.0, gt=0, description="Longest wait between two attempts "
                                   "to reopen a lost camera, s (backoff from 0.5 s).")

    @model_validator(mode="after")
    def _one_gain(self):
        if self.gain_db is not None and self.gain_raw is not None:
            raise ValueError("give gain_db or gain_raw, not both")
        if self.roi_px is not None:
            x, y, w, h = self.roi_px
            if x < 0 or y < 0 or w < 1 or h < 1:
                raise ValueError(f"roi_px {list(self.roi_px)}: x, y must be >= 0, w, h >= 1")
        return self


def load_aravis():
    """(Aravis, GLib) from PyGObject, or :class:`AravisUnavailable` naming what is missing."""
    try:
        import gi
    except ImportError:
        raise AravisUnavailable(f"the aravis camera needs PyGObject (module gi), which is not "
                                f"installed: {INSTALL_HINT}") from None
    try:
        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis, GLib
    except (ValueError, ImportError):
        raise AravisUnavailable(f"the aravis camera needs the Aravis 0.8 GObject typelib, which "
                                f"is not installed: {INSTALL_HINT}") from None
    return Aravis, GLib


def build(settings: AravisCameraSettings, context: RigContext):
    aravis, glib = load_aravis()
    return AravisCamera(settings, context, aravis, glib)


@hookimpl
def dropwatch_cameras():
    yield Registration("aravis", build, AravisCameraSettings,
                       "A GenICam camera (GigE Vision, USB3 Vision) through Aravis: ROI, "
                       "exposure, gain, hardware or software trigger, zero-copy frames.")
