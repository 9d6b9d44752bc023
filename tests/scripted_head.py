"""A scripted head for the loop's tests: a row of nozzles at 45° (so both views separate them),
a strobe that takes the firing pattern, a camera whose frames carry each fired nozzle's true
droplet, and a detector that sees every one of them (their exact projections).
``make_head_monitor`` wires them to the real Monitor (with the real matcher,
``dropwatch.monitor.locate_many``), Recorder and Dispatcher, as :mod:`scripted_loop` does for one
nozzle."""

import numpy as np

from dropwatch.config import MonitorSection, ProcessSection
from dropwatch.geometry import stereo
from dropwatch.geometry.calibration import cube_points_um, fit_calibration
from dropwatch.head.fields import plan_fields
from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from dropwatch.monitor.loop import Monitor
from dropwatch.monitor.loop_head_watch import watch_field
from dropwatch.monitor.rig import Rig
from dropwatch.nozzles import HeadLayout, NozzleRow
from dropwatch.process.head_process import HeadProcess
from dropwatch.storage.recorder import Recorder
from dropwatch.types import DetectStatus, Frame, Polarity, ViewResult

from scripted_loop import P, Q, VIEWS, Alarm, Strobe

PITCH_UM = 100.0
LAYOUT = HeadLayout([NozzleRow("A", 4, PITCH_UM, 45.0)])
SPEEDS_M_S = {"A1": 1.00, "A2": 1.05, "A3": 1.10, "A4": 1.15}  # µm/µs too


def watch(ids=None, fire_every=1):
    field = plan_fields(LAYOUT, span_um=1000.0, centre_um=(0.0, 0.0, 0.0),
                        fire_every=fire_every)[0]
    return watch_field(LAYOUT, field, ids or field.nozzles)


class HeadStrobe(Strobe):
    selected: list | None = None

    def __init__(self):
        self.patterns = []  # every pattern it was told, in order

    def select_nozzles(self, ids):
        self.selected = list(ids)
        self.patterns.append(self.selected)


class HeadCamera:
    """Each frame: the fired nozzles' droplets at the strobe's delay, 0.3 µm of scatter; the
    nozzles in ``dead`` never jet; ``speeds`` (per nozzle, µm/µs) may be changed mid-run."""

    def __init__(self, strobe, reference_um, dead=(), seed=1):
        self.strobe, self.reference = strobe, np.asarray(reference_um, float)
        self.dead, self.speeds = set(dead), dict(SPEEDS_M_S)
        self.rng, self.n = np.random.default_rng(seed), 0

    def grab(self, timeout_s):
        self.n += 1
        fired = self.strobe.selected or []
        tips = LAYOUT.positions_um(self.reference, fired)
        truth = []
        for nozzle, tip in zip(fired, tips):
            fall = (self.strobe.delay_us - 400.0) * self.speeds[nozzle]
            pos = tip + (0.0, 0.0, -fall) + self.rng.normal(0.0, 0.3, 3)
            truth.append({"nozzle": nozzle, "droplet_um": pos,
                          "present": nozzle not in self.dead})
        return Frame(np.zeros((480, 640), np.uint8), self.n, float(self.n),
                     self.strobe.delay_us, truth={"nozzles": truth})

    def close(self): ...


class HeadDetector:
    """Every present droplet of the last frame, in the same order in both views."""

    def __init__(self, camera):
        self.camera, self.last = camera, None

    def detect_all(self, image, views, polarity):
        present = [t["droplet_um"] for t in self.last.truth["nozzles"] if t["present"]]
        return [[ViewResult(v.name, DetectStatus.OK, *stereo.project(M, p), 12.0)
                 for p in present] for v, M in zip(views, (P, Q))]

    def detect(self, image, views, polarity):  # never used on a head
        raise AssertionError("the head's loop must use detect_all")


def make_head_monitor(tmp_path, *, dead=(), process=None, ids=None, strobe=None,
                      tolerance=None, policy=None, sizer=None, fire_every=1):
    """(monitor, recorder, camera, alarm): ``process`` a ProcessSection (None: health only)."""
    w = watch(ids, fire_every)
    strobe = strobe or HeadStrobe()
    camera = HeadCamera(strobe, w.reference_um, dead)
    detector = HeadDetector(camera)
    grab = camera.grab

    def remembering_grab(timeout_s):
        detector.last = grab(timeout_s)
        return detector.last

    camera.grab = remembering_grab
    good = Alarm()
    rig = Rig(stage=None, strobe=strobe, camera=camera, detector=detector,
              alarms=[("good", good)], polarity=Polarity.DARK, views=VIEWS)
    world = cube_points_um((0, 0, 0), 400)
    cal = fit_calibration(world, stereo.project(P, world), stereo.project(Q, world))
    monitor = MonitorSection(tolerance=tolerance or {"speed_m_s": (0.9, 1.3)},
                             tracking_window_px=0)
    recorder = Recorder(tmp_path / "run.sqlite")
    dispatcher = Dispatcher(rig.alarms, tmp_path / "outbox.sqlite",
                            DeliveryPolicy(backoff_initial_s=0.01, drain_timeout_s=0.3))
    head_process = HeadProcess(process, w.ids, w.shifts_um, policy) if process else None
    m = Monitor(rig, cal, monitor, recorder, dispatcher, process=head_process, head=w,
                sizer=sizer)
    return m, recorder, camera, good


def process_section(**overrides) -> ProcessSection:
    return ProcessSection(**{"subgroup_cycles": 4, "baseline_subgroups": 3, "clog_cycles": 3,
                             "landing_tolerance_um": None, **overrides})
