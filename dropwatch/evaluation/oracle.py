"""The oracle floor: the accuracy that the exact image centres of the same droplets give through
the same calibration procedure — what the calibration data allows any detector.

A simulated camera knows each frame's exact centres (``Frame.truth``'s ``centres_px``). The oracle
rig is the same rig with a detector that reports those centres instead of looking at the image;
built fresh from the same seeded config, it sees the same droplets as the detector under test.
"""

from __future__ import annotations

import dataclasses

from dropwatch.monitor.rig import Rig
from dropwatch.types import DetectStatus, TruthKey, ViewResult


class _RememberingCamera:
    """The rig's camera, remembering the last frame so the exact detector can read its truth."""

    def __init__(self, camera) -> None:
        self.camera = camera
        self.last = None

    def grab(self, timeout_s: float):
        self.last = self.camera.grab(timeout_s)
        return self.last

    def close(self) -> None:
        self.camera.close()


class _ExactDetector:
    """Reports the exact image centres the simulator rendered (status none without a droplet)."""

    def __init__(self, camera: _RememberingCamera) -> None:
        self.camera = camera

    def detect(self, image, views, polarity):
        truth = self.camera.last.truth if self.camera.last is not None else None
        if not truth or not truth.get(TruthKey.PRESENT, True):
            return [ViewResult(v.name, DetectStatus.NONE, message="no droplet") for v in views]
        return [ViewResult(v.name, DetectStatus.OK,
                           *map(float, truth[TruthKey.CENTRES_PX][v.name])) for v in views]


def oracle_rig(rig: Rig) -> Rig:
    """The same rig, its detector replaced by the exact centres."""
    camera = _RememberingCamera(rig.camera)
    return dataclasses.replace(rig, camera=camera, detector=_ExactDetector(camera))
