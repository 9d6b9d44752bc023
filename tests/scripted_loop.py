"""A scripted rig for the loop's tests: a camera whose frames carry the true droplet position, a
strobe that only remembers its delay, alarm targets that take or refuse, and ``make_monitor``
wiring them to the real Monitor, Recorder and Dispatcher with a calibration fitted exactly."""

import numpy as np

from dropwatch.config import MonitorSection
from dropwatch.geometry import stereo
from dropwatch.geometry.calibration import cube_points_um, fit_calibration
from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.monitor.loop import Monitor
from dropwatch.monitor.rig import Rig
from dropwatch.storage.recorder import Recorder
from dropwatch.types import DetectStatus, Frame, Polarity, ViewRect, ViewResult

from helpers import look_at_camera

P = look_at_camera((0, -50_000, 0), (0, 0, 0))
Q = look_at_camera((-50_000, 800, 30), (0, 0, 0), pp=(480, 240))
VIEWS = (ViewRect("real", 0, 0, 320, 480), ViewRect("mirror", 320, 0, 320, 480))
SPEED_UM_PER_US = 1.0


class ScriptedCamera:
    """Test double: frames carry the true position in ``truth``; some grabs fail on purpose."""

    def __init__(self, strobe, failures=(), frames=None, knows_delay=True):
        self.strobe, self.failures, self.n = strobe, set(failures), 0
        self.frames, self.knows_delay = frames, knows_delay

    def grab(self, timeout_s):
        if self.frames is not None and self.n >= self.frames:
            raise EOFError("end of the recording")
        self.n += 1
        if self.n in self.failures:
            raise TimeoutError("no trigger")
        pos = np.array([1.0, -2.0, -(self.strobe.delay_us - 400) * SPEED_UM_PER_US])
        delay_us = self.strobe.delay_us if self.knows_delay else float("nan")
        return Frame(np.zeros((480, 640), np.uint8), self.n, float(self.n), delay_us,
                     truth={"droplet_um": pos})

    def close(self): ...


class Strobe:
    delay_us = 0.0

    def set_timing(self, delay_us, pulse_width_us):
        self.delay_us = delay_us

    def arm(self): ...
    def fire(self): ...
    def close(self): ...


class Alarm:
    def __init__(self, fail=False):
        self.fail, self.events = fail, []

    def deliver(self, event):
        if self.fail:
            raise ConnectionError("PLC unreachable")
        self.events.append(event)

    def close(self): ...


def make_monitor(tmp_path, failures=(), broken=(), box=None, **camera_options):
    strobe = Strobe()
    camera = ScriptedCamera(strobe, failures, **camera_options)
    frames = {}

    class Detector:
        def detect(self, image, views, polarity):
            n = camera.n
            if n in broken:
                raise RuntimeError("detector crashed")
            pos = frames[n]
            ua, ub = stereo.project(P, pos), stereo.project(Q, pos)
            return [ViewResult("real", DetectStatus.OK, *ua), ViewResult("mirror", DetectStatus.OK, *ub)]

    grab = camera.grab

    def recording_grab(timeout_s):
        frame = grab(timeout_s)
        frames[frame.index] = frame.truth["droplet_um"]
        return frame

    camera.grab = recording_grab
    good, bad = Alarm(), Alarm(fail=True)
    rig = Rig(stage=None, strobe=strobe, camera=camera, detector=Detector(),
              alarms=[("bad", bad), ("good", good)], polarity=Polarity.DARK, views=VIEWS)
    world = cube_points_um((0, 0, 0), 400)
    cal = fit_calibration(world, stereo.project(P, world), stereo.project(Q, world))
    tolerance = {"box_um": box or {}, "speed_m_s": (0.9, 1.1)}
    monitor = MonitorSection(tolerance=tolerance)
    recorder = Recorder(tmp_path / "run.sqlite")
    dispatcher = Dispatcher(rig.alarms, tmp_path / "outbox.sqlite",
                            DeliveryPolicy(backoff_initial_s=0.01, drain_timeout_s=0.3))
    return Monitor(rig, cal, monitor, recorder, dispatcher), recorder, good
