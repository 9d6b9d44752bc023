import pytest

from dropwatch.config import load_config
from dropwatch.evaluation import EvalContext
from dropwatch.plugin_host import build_registry, make_plugin_manager


@pytest.fixture(scope="session")
def sim_registry():
    return build_registry(make_plugin_manager())


@pytest.fixture(scope="session")
def sim_ctx(sim_registry):
    """One quick-mode context on the embedded simulated rig, so its calibration is made once."""
    return EvalContext(load_config(None, sim_registry), sim_registry, quick=True)


@pytest.fixture
def ctx(sim_ctx):
    """The shared quick context: one calibration for the whole session."""
    return sim_ctx


class NoVoltageStrobe:
    """A real strobe's surface: timing and trigger, no set_drive_voltage_V."""

    def __init__(self, inner):
        self._inner = inner

    def set_timing(self, delay_us, pulse_width_us):
        self._inner.set_timing(delay_us, pulse_width_us)

    def arm(self):
        self._inner.arm()

    def fire(self):
        self._inner.fire()

    def close(self):
        self._inner.close()


@pytest.fixture
def real_strobe_ctx(sim_ctx, sim_registry, monkeypatch):
    """A quick context whose rigs have a strobe without set_drive_voltage_V (the sim rig's
    calibration is reused: the optics are the same)."""
    ctx = EvalContext(load_config(None, sim_registry), sim_registry, quick=True,
                      _calibration=sim_ctx.calibration())
    build = ctx.rig

    def rig(config=None):
        r = build(config)
        r.strobe = NoVoltageStrobe(r.strobe)
        return r

    monkeypatch.setattr(ctx, "rig", rig)
    return ctx


@pytest.fixture(scope="session")
def realistic_ctx(sim_ctx):
    """The embedded sim rig has its error sources on: droplet jitter, a 2 px lens distortion,
    stage error and backlash, vignetting, shot and read noise."""
    assert sim_ctx.config.raw["strobe"]["position_jitter_um"] > 0
    assert sim_ctx.config.raw["camera"]["distortion_corner_px"] > 0
    return sim_ctx
