"""The interface through which the evaluation asks a plugin type what it can simulate
(:class:`dropwatch.simulation.Simulation`, :mod:`dropwatch.evaluation.rig_variants`): the core
names
error sources and conditions, the plugin maps them to its settings."""

import ast
import copy

import pytest

from dropwatch.config import parse_config
from dropwatch.evaluation import budget, closed_loop, rig_variants, size_shots
from dropwatch.hookspecs import Registration, Settings, hookimpl
from dropwatch.plugin_host import build_registry, make_plugin_manager
from dropwatch.simulation import Condition, ErrorSource, Simulation

# Every need a section has of the rig, so a new one must be declared by the sim to be used.
NEEDS = ({s for _, _, s in budget.STEPS if s != budget.ORACLE} | {ErrorSource.DROPLET_JITTER}
         | set(closed_loop.FAULTS) | {Condition.AMBIENT_LIGHT, Condition.MIRROR_ANGLE_DEG}
         | set(size_shots.SHAPE))


def test_the_sections_need_every_name_the_core_defines():
    assert NEEDS == set(ErrorSource) | set(Condition)


@pytest.mark.parametrize("need", sorted(NEEDS), ids=str)
def test_the_sim_rig_declares_every_need_of_the_sections(sim_ctx, need):
    assert rig_variants.missing(sim_ctx.config, sim_ctx.registry, need) == ""
    assert rig_variants.types_that(sim_ctx.registry, need) == ["sim"]


def test_switching_every_source_off_gives_valid_settings_that_really_are_off(sim_ctx):
    changes = rig_variants.switch_off(sim_ctx.config, sim_ctx.registry, *ErrorSource)
    assert set(changes) == {"stage", "strobe", "camera"}
    config = sim_ctx.variant(changes)  # validated again by each type's settings model
    for role, change in changes.items():
        settings = config.plugins[role].settings
        assert {k: getattr(settings, k) for k in change} == {
            k: tuple(v) if isinstance(v, list) else v for k, v in change.items()}
    # Each call gives a fresh copy: a section may add to it without touching the declaration.
    changes["stage"]["backlash_um"].append(9.0)
    assert rig_variants.switch_off(sim_ctx.config, sim_ctx.registry, ErrorSource.STAGE_ERROR)[
        "stage"]["backlash_um"] == [0.0, 0.0, 0.0]


def test_conditions_are_set_and_read_back_through_the_plugins_settings(sim_ctx):
    values = {Condition.AMBIENT_LIGHT: 0.2, Condition.MIRROR_ANGLE_DEG: 40.0,
              Condition.NOZZLE_DRIFT_UM_PER_1000: [1.0, 2.0, 0.0], Condition.DRIVE_STEP_V: -0.5,
              Condition.DRIVE_STEP_AT_DROPLET: 11, Condition.CLOG_AT_DROPLET: 21}
    config = sim_ctx.variant(rig_variants.set_conditions(sim_ctx.config, sim_ctx.registry, values))
    got = {c: rig_variants.value_of(config, sim_ctx.registry, c) for c in values}
    assert got == {**values, Condition.NOZZLE_DRIFT_UM_PER_1000: (1.0, 2.0, 0.0)}


def test_at_rest_switches_the_droplet_jitter_off(realistic_ctx):
    assert realistic_ctx.config.plugins["strobe"].settings.position_jitter_um > 0
    rest = realistic_ctx.at_rest().plugins["strobe"].settings
    assert (rest.position_jitter_um, rest.speed_jitter_m_s, rest.delay_jitter_us) == (0, 0, 0)


def test_the_simulated_printer_is_the_sims_alarm_and_the_log_is_not(sim_registry):
    assert rig_variants.printer_type(sim_registry) == "sim"
    assert rig_variants.printer_type(sim_registry, ("strobe", "sim")) == "sim"
    assert sim_registry.get("alarm", "log").simulation is None


def _with(ctx, role, section):
    raw = copy.deepcopy(ctx.config.raw)
    raw[role] = section
    return parse_config(raw, ctx.registry, f"{role}-{section['type']}.yaml")


def test_a_real_camera_is_not_simulated_and_says_who_could(sim_ctx):
    config = _with(sim_ctx, "camera", {"type": "opencv", "source": "frames.avi"})
    assert not rig_variants.is_simulated(config, sim_ctx.registry, "camera")
    why = rig_variants.missing(config, sim_ctx.registry, ErrorSource.SENSOR_NOISE)
    assert why == ("the camera (opencv) cannot switch off sensor noise; camera type sim does it "
                   "with camera.read_noise_e, camera.full_well_e, camera.bit_depth")
    # The other roles are still simulated.
    assert not rig_variants.missing(config, sim_ctx.registry, ErrorSource.STAGE_ERROR)
    with pytest.raises(rig_variants.NotSimulated, match=r"camera \(opencv\) cannot set ambient_light;"):
        rig_variants.set_conditions(config, sim_ctx.registry, {Condition.AMBIENT_LIGHT: 0.1})
    with pytest.raises(rig_variants.NotSimulated):
        rig_variants.value_of(config, sim_ctx.registry, Condition.MIRROR_ANGLE_DEG)


@pytest.mark.parametrize("role", ["stage", "strobe", "camera"])
def test_replay_types_simulate_nothing(sim_registry, role):
    assert rig_variants.simulation(sim_registry, role, "replay") is None
    assert rig_variants.simulation(sim_registry, role, "no-such-type") is None


def test_a_real_strobe_keeps_its_droplets_as_they_are(sim_ctx):
    config = _with(sim_ctx, "strobe", {"type": "serial", "port": "/dev/ttyACM0"})
    assert sim_ctx.at_rest(config) is config
    assert "strobe type sim" in closed_loop.why_unavailable(config, sim_ctx.registry)
    with pytest.raises(rig_variants.NotSimulated, match=r"strobe \(serial\) cannot switch off "
                       "droplet jitter; strobe type sim does it"):
        rig_variants.switch_off(config, sim_ctx.registry, ErrorSource.DROPLET_JITTER)


class _CamSettings(Settings):
    noise: float = 1.0
    room_lux: float = 0.0


class _OtherSim:
    """A third party's simulated camera: the same names mapped to settings of its own."""

    @hookimpl
    def dropwatch_cameras(self):
        yield Registration("other", lambda s, c: None, _CamSettings, "test camera",
                           simulation=Simulation(
                               error_sources={"sensor_noise": {"noise": 0.0}},
                               conditions={"ambient_light": "room_lux"}))


def test_another_plugin_maps_the_same_names_to_its_own_settings(sim_ctx):
    registry = build_registry(make_plugin_manager([_OtherSim()]))
    raw = copy.deepcopy(sim_ctx.config.raw)
    raw["camera"] = {"type": "other"}
    config = parse_config(raw, registry, "other.yaml")
    assert rig_variants.switch_off(config, registry, ErrorSource.SENSOR_NOISE) == {
        "camera": {"noise": 0.0}}
    assert rig_variants.set_conditions(config, registry, {Condition.AMBIENT_LIGHT: 0.3}) == {
        "camera": {"room_lux": 0.3}}
    assert rig_variants.types_that(registry, Condition.AMBIENT_LIGHT) == ["other", "sim"]
    assert "camera (other) cannot switch off lens distortion" in rig_variants.missing(
        config, registry, ErrorSource.LENS_DISTORTION)


def test_a_simulation_accepts_only_the_names_the_core_defines():
    with pytest.raises(ValueError, match="ErrorSource 'read_noise'.*known: sensor_noise"):
        Simulation(error_sources={"read_noise": {}})
    with pytest.raises(ValueError, match="Condition 'room_light'"):
        Simulation(conditions={"room_light": "ambient_light"})
    s = Simulation(error_sources={"stage_error": {"a": 1}}, conditions={"drive_step_V": "v"})
    assert list(s.error_sources) == [ErrorSource.STAGE_ERROR]
    with pytest.raises(TypeError):
        s.conditions[Condition.DRIVE_STEP_V] = "w"  # frozen: a declaration is read-only


# The sim's setting names that the evaluation still spells, and why: they are the report's
# figure keys and table columns, kept as they were, not settings changed or read.
FIGURE_KEYS = {"ambient_light", "mirror_angle_deg", "drift_um_per_1000", "drive_step_V",
               "drive_voltage_V"}


def test_no_evaluation_module_spells_a_sim_setting_or_type(repo_root, sim_registry):
    settings = set()
    for role in ("stage", "strobe", "camera", "alarm"):
        settings |= set(sim_registry.get(role, "sim").settings.model_fields)
    found = []
    for path in sorted((repo_root / "dropwatch" / "evaluation").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not (isinstance(node, ast.Constant) and isinstance(node.value, str)):
                continue
            name = path.relative_to(repo_root).as_posix()
            if node.value in settings - FIGURE_KEYS:
                found.append(f"{name}:{node.lineno}: setting {node.value!r}")
            if node.value in ("sim", "replay"):  # plugin type names
                found.append(f"{name}:{node.lineno}: type {node.value!r}")
    assert not found, "\n".join(found)
