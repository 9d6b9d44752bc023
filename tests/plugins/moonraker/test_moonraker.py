"""The moonraker stage and alarm, built through the real plugin host, against a local HTTP peer
that answers as Moonraker (with Klipper behind it) does."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest
from pydantic import ValidationError

from dropwatch import RigContext
from dropwatch.config import ConfigError, parse_config
from dropwatch.plugin_host import build_registry, make_plugin_manager
from correction_harness import correction, through_core
from dropwatch.types import Event, EventKind, Polarity, TargetRefused
from dropwatch_plugins.moonraker import MoonrakerAlarm
from dropwatch_plugins.moonraker_http import KlippyUnavailable, MoonrakerError

from emulators.moonraker import Klipper, MoonrakerPeer

CONTEXT = RigContext(polarity=Polarity.DARK, views=(), config_dir=Path("."))


@pytest.fixture(scope="module")
def registry():
    return build_registry(make_plugin_manager())


@pytest.fixture
def peer():
    with MoonrakerPeer() as p:
        yield p


def build(registry, role, **settings):
    reg = registry.get(role, "moonraker")
    return reg.factory(reg.settings.model_validate(settings), CONTEXT)


@pytest.fixture
def outbox(tmp_path):
    return tmp_path / "outbox.sqlite"


def event(kind, n=0, **details):
    return Event(kind, cycle=n, t_s=float(n), message="test",
                 details={"event_id": f"{kind.value}-{n}", **details})


# --- stage ---------------------------------------------------------------------------------


def test_stage_moves_with_g90_g1_m400_and_reads_the_position_back(registry, peer):
    stage = build(registry, "stage", url=peer.url, speed_mm_s=10)
    stage.move_to(1500.0, 2000.2, 3000.0)  # 0.1 µm steps (4 decimals of mm)
    stage.wait_settled(5.0)
    assert peer.scripts == ["G90\nG1 X1.5000 Y2.0002 Z3.0000 F600", "M400"]
    assert stage.position_um() == pytest.approx((1500.0, 2000.2, 3000.0))
    method, path, _ = peer.requests[-1]
    assert (method, path) == ("GET", "/printer/objects/query?toolhead=position")


def test_position_source_toolhead_includes_the_gcode_offset_gcode_move_does_not(registry, peer):
    peer.klipper.homing_origin[:3] = [0.01, 0.0, 0.0]  # SET_GCODE_OFFSET X=0.01 was active
    toolhead = build(registry, "stage", url=peer.url)
    gcode = build(registry, "stage", url=peer.url, position_source="gcode_move")
    toolhead.move_to(1000.0, 0.0, 0.0)
    assert toolhead.position_um() == pytest.approx((1010.0, 0.0, 0.0))
    assert gcode.position_um() == pytest.approx((1000.0, 0.0, 0.0))


def test_klipper_errors_reach_the_caller_with_klippers_message(registry):
    with MoonrakerPeer(Klipper(homed=False)) as peer:
        stage = build(registry, "stage", url=peer.url)
        with pytest.raises(MoonrakerError, match=r"^Must home axis first: 1\.000 0\.000") as exc:
            stage.move_to(1000.0, 0.0, 0.0)
        assert exc.value.code == 400 and not isinstance(exc.value, ConnectionError)
        peer.klipper.run("G28")
        with pytest.raises(MoonrakerError, match=r"Move out of range: 400\.000 0\.000 0\.000"):
            stage.move_to(400_000.0, 0.0, 0.0)
        assert stage.position_um() == (0.0, 0.0, 0.0)  # the failed move did not happen


def test_wait_settled_times_out_while_m400_is_still_waiting(registry, peer):
    stage = build(registry, "stage", url=peer.url)
    peer.klipper.m400_s = 1.0
    with pytest.raises(TimeoutError, match="move not finished after 0.2 s"):
        stage.wait_settled(0.2)


def test_stage_rejects_non_finite_targets_before_sending(registry, peer):
    stage = build(registry, "stage", url=peer.url)
    with pytest.raises(ValueError, match="cannot move"):
        stage.move_to(float("nan"), 0.0, 0.0)
    assert peer.scripts == []


# --- alarm: scripts ------------------------------------------------------------------------


def test_configured_kinds_run_their_script_and_the_others_are_ignored(registry, peer):
    alarm = build(registry, "alarm", url=peer.url,
                  scripts={"out_of_tolerance": "PAUSE", "missing_droplet": "M117 miss {cycle:d}"})
    alarm.deliver(event(EventKind.OUT_OF_TOLERANCE, 1))
    alarm.deliver(event(EventKind.CAMERA_FAULT, 2))  # not configured: nothing sent
    alarm.deliver(event(EventKind.MISSING_DROPLET, 3))
    assert peer.scripts == ["PAUSE", "M117 miss 3"]
    assert peer.klipper.paused


def test_a_redelivered_event_runs_once(registry, peer):
    alarm = build(registry, "alarm", url=peer.url)
    e = event(EventKind.OUT_OF_TOLERANCE, 1)
    alarm.deliver(e)
    alarm.deliver(e)  # the core delivers at least once
    assert peer.scripts == ["PAUSE"]


RELATIVE = "SET_GCODE_OFFSET X_ADJUST={dx_mm:.4f} Y_ADJUST={dy_mm:.4f} Z_ADJUST={dz_mm:.4f}"


def test_the_default_correction_sets_the_absolute_offset_from_the_one_read_at_start(
        registry, peer, outbox):
    peer.klipper.homing_origin[:3] = [0.010, 0.0, 0.0]  # an offset the printer already had
    alarm = build(registry, "alarm", url=peer.url, min_interval_s=0)
    dispatcher, results, _ = through_core(outbox, alarm, [correction(1, dx_um=2.0, dy_um=-1.0)])
    assert peer.scripts == ["SET_GCODE_OFFSET X=0.0120 Y=-0.0010"] and results[0].applied
    state = dispatcher.ledger.load("printer")
    assert state.base_um == pytest.approx((10.0, 0.0, 0.0))
    assert state.total_um == pytest.approx((2.0, -1.0, 0.0))


def test_correction_is_clamped_per_axis_and_about_the_offset_read_at_start(registry, peer,
                                                                           outbox):
    peer.klipper.homing_origin[:3] = [0.010, 0.0, 0.0]
    alarm = build(registry, "alarm", url=peer.url, max_step_um=5.0, max_offset_um=8.0,
                  min_interval_s=0, scripts={"correction": RELATIVE})
    through_core(outbox, alarm, [correction(1, dx_um=12.0, dy_um=-3.0, dz_um=-40.0),
                                 correction(2, dx_um=12.0),  # cut to 8 µm from the base
                                 correction(3, dx_um=-1.0, dz_um=0.5)])
    assert peer.scripts == ["SET_GCODE_OFFSET X_ADJUST=0.0050 Y_ADJUST=-0.0030 Z_ADJUST=-0.0050",
                            "SET_GCODE_OFFSET X_ADJUST=0.0030 Y_ADJUST=0.0000 Z_ADJUST=0.0000",
                            "SET_GCODE_OFFSET X_ADJUST=-0.0010 Y_ADJUST=0.0000 Z_ADJUST=0.0005"]
    assert peer.klipper.homing_origin[:3] == pytest.approx([0.017, -0.003, -0.0045])


def test_a_correction_too_soon_waits_for_min_interval_s(registry, peer, outbox):
    # It used to be skipped; the process waits for its outcome, so it is held, not lost.
    sent_at, set_offset = [], peer.klipper.commands["SET_GCODE_OFFSET"]

    def timed(params):
        sent_at.append(time.monotonic())
        set_offset(params)

    peer.klipper.commands["SET_GCODE_OFFSET"] = timed
    alarm = build(registry, "alarm", url=peer.url, min_interval_s=0.3)
    _, results, _ = through_core(outbox, alarm, [correction(1, dx_um=1.0),
                                                 correction(2, dx_um=1.0)])
    assert peer.scripts == ["SET_GCODE_OFFSET X=0.0010 Y=0.0000",
                            "SET_GCODE_OFFSET X=0.0020 Y=0.0000"]
    assert sent_at[1] - sent_at[0] >= 0.3 and [r.applied for r in results] == [True, True]


def test_a_relative_step_whose_answer_was_lost_is_read_back_not_applied_twice(registry, peer,
                                                                              outbox):
    alarm = build(registry, "alarm", url=peer.url, min_interval_s=0,
                  scripts={"correction": "SET_GCODE_OFFSET X_ADJUST={dx_mm:.4f}"})
    peer.lose_answers = 1  # Klipper applies it, then the connection drops: no answer
    dispatcher, results, notices = through_core(outbox, alarm, [correction(1, dx_um=2.0)])
    assert peer.scripts == ["SET_GCODE_OFFSET X_ADJUST=0.0020"]
    assert peer.klipper.homing_origin == [0.002, 0.0, 0.0, 0.0]  # one step, not two
    [result] = results
    assert result.applied and "read back" in result.message
    assert dispatcher.ledger.load("printer").total_um == pytest.approx((2.0, 0.0, 0.0))
    assert [n.kind for n in notices] == [EventKind.LINK_LOST]


def test_a_correction_klipper_refuses_is_parked_and_not_counted(registry, peer, outbox):
    alarm = build(registry, "alarm", url=peer.url, min_interval_s=0)
    peer.klipper.fail["SET_GCODE_OFFSET"] = "Offset locked while printing"
    dispatcher, results, notices = through_core(outbox, alarm, [correction(1, dx_um=3.0)])
    assert peer.scripts == ["SET_GCODE_OFFSET X=0.0030 Y=0.0000"]  # once: not retried
    assert not results[0].applied and peer.klipper.homing_origin[:3] == [0.0, 0.0, 0.0]
    [fault] = notices
    assert fault.kind is EventKind.PLUGIN_FAULT
    assert "SET_GCODE_OFFSET X=0.0030" in fault.message and "Offset locked" in fault.message
    assert dispatcher.ledger.load("printer").total_um == (0.0, 0.0, 0.0)


def test_an_invalid_correction_is_parked_not_retried_forever(registry, peer, outbox):
    alarm = build(registry, "alarm", url=peer.url)
    dispatcher, results, notices = through_core(outbox, alarm, [
        correction(1, dx_um=float("nan")), correction(2, dx_um="5")])
    assert peer.scripts == [] and [r.applied for r in results] == [False, False]
    assert [n.kind for n in notices] == [EventKind.PLUGIN_FAULT] * 2
    assert len(dispatcher.outbox.parked("printer")) == 2


@pytest.mark.parametrize("scripts, problem", [
    ({"out_of_tolerance": "PAUSE {dx_mm}"}, "unknown placeholder {dx_mm}"),
    ({"correction": "SET_GCODE_OFFSET X_ADJUST={dx_mn}"}, "unknown placeholder {dx_mn}"),
    ({"correction": "SET_GCODE_OFFSET X_ADJUST={dx_mm.real}"}, "unknown placeholder"),
    ({"correction": "SET_GCODE_OFFSET X_ADJUST={dx_mm!r}"}, "only a plain format spec"),
    ({"correction": "SET_GCODE_OFFSET X_ADJUST={dx_mm:d}"}, "{dx_mm:d}"),
    ({"correction": "SET_GCODE_OFFSET X_ADJUST={}"}, "unknown placeholder {}"),
    ({"out_of_tolerance": "PAUSE {"}, "write {{ }} for braces"),
    ({"out_of_tolerance": " "}, "empty script"),
    ({"out_of_tolerence": "PAUSE"}, "out_of_tolerance"),
])
def test_templates_are_checked_when_the_config_is_loaded(registry, scripts, problem):
    with pytest.raises(ValidationError) as exc:
        registry.get("alarm", "moonraker").settings(scripts=scripts)
    assert problem in str(exc.value)


def test_a_bad_url_is_a_config_error(registry):
    with pytest.raises(ValidationError, match="expected http://host"):
        registry.get("stage", "moonraker").settings(url="printer.local:7125")


def test_a_template_error_is_one_config_line_naming_the_key(registry):
    data = {"rig": {"name": "t"}, "scene": {"views": {"real": [0, 0, 8, 8],
                                                      "mirror": [8, 0, 8, 8]}},
            "stage": {"type": "sim"}, "strobe": {"type": "sim"}, "camera": {"type": "sim"},
            "detector": {"type": "paper"},
            "alarms": [{"type": "moonraker", "scripts": {"correction": "X={dx_nm}"}}]}
    with pytest.raises(ConfigError, match=r"alarms\[0\]\.scripts.*unknown placeholder {dx_nm}"):
        parse_config(data, registry)


def test_a_command_the_printer_does_not_know_is_a_start_up_error(registry, peer):
    # Klipper would answer "ok" and only print 'Unknown command:"PAUS"': check it up front.
    with pytest.raises(ValueError, match="PAUS is not a G-code command.*did you mean PAUSE"):
        build(registry, "alarm", url=peer.url, scripts={"out_of_tolerance": "PAUS"})
    build(registry, "alarm", url=peer.url, scripts={"out_of_tolerance": "PAUS"},
          check_commands=False)


def test_printer_down_at_start_up_is_checked_before_the_first_event(registry, peer):
    peer.stop()
    alarm = build(registry, "alarm", url=peer.url, scripts={"out_of_tolerance": "PAUS"})
    peer.start()
    with pytest.raises(TargetRefused, match="PAUS is not a G-code command"):  # parked at once
        alarm.deliver(event(EventKind.OUT_OF_TOLERANCE))
    assert peer.scripts == []


# --- alarm: errors and the link --------------------------------------------------------------


def test_a_refused_script_is_refused_with_moonrakers_message(registry, peer):
    alarm = build(registry, "alarm", url=peer.url)
    peer.klipper.fail["PAUSE"] = "Print is not running"
    with pytest.raises(TargetRefused, match="'PAUSE'.*: Print is not running$"):
        alarm.deliver(event(EventKind.OUT_OF_TOLERANCE))  # the core parks it, never retries


def test_refused_connection_then_restart_on_the_same_port(registry, peer):
    alarm = build(registry, "alarm", url=peer.url)
    e = event(EventKind.OUT_OF_TOLERANCE, 7)
    peer.stop()
    with pytest.raises(ConnectionError, match="Connection refused"):
        alarm.deliver(e)
    peer.start()  # same port: the core's retry of the same event now succeeds
    alarm.deliver(e)
    assert peer.scripts == ["PAUSE"]


def test_klippy_disconnected_is_a_link_problem(registry, peer):
    alarm = build(registry, "alarm", url=peer.url)
    peer.klippy_connected = False
    with pytest.raises(KlippyUnavailable, match="Klippy Host not connected") as exc:
        alarm.deliver(event(EventKind.OUT_OF_TOLERANCE))
    assert isinstance(exc.value, ConnectionError)


def test_no_answer_is_a_timeout(registry):
    with socket.socket() as silent:  # accepts connections (backlog) and never answers
        silent.bind(("127.0.0.1", 0))
        silent.listen(4)
        url = f"http://127.0.0.1:{silent.getsockname()[1]}"
        alarm = build(registry, "alarm", url=url, timeout_s=0.3, check_commands=False)
        with pytest.raises(TimeoutError, match="no answer within 0.3 s"):
            alarm.deliver(event(EventKind.OUT_OF_TOLERANCE))


def test_api_key_header(registry, monkeypatch):
    with MoonrakerPeer(api_key="s3cret") as peer:
        with pytest.raises(MoonrakerError, match="Unauthorized") as exc:
            build(registry, "stage", url=peer.url, api_key="wrong").position_um()
        assert exc.value.code == 401
        monkeypatch.setenv("DROPWATCH_TEST_KEY", "s3cret")
        stage = build(registry, "stage", url=peer.url, api_key_env="DROPWATCH_TEST_KEY")
        assert stage.position_um() == (0.0, 0.0, 0.0)
        assert peer.requests[-1][2]["X-Api-Key"] == "s3cret"
    monkeypatch.delenv("DROPWATCH_TEST_KEY")
    with pytest.raises(ValueError, match="DROPWATCH_TEST_KEY is not set"):
        build(registry, "stage", api_key_env="DROPWATCH_TEST_KEY")


def test_through_the_core_outbox_a_printer_that_was_down_gets_each_event_once(registry, peer,
                                                                              tmp_path):
    from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher

    alarm = build(registry, "alarm", url=peer.url, min_interval_s=0)
    peer.stop()
    policy = DeliveryPolicy(backoff_initial_s=0.01, backoff_max_s=0.05, drain_timeout_s=5)
    dispatcher = Dispatcher([("printer", alarm)], tmp_path / "outbox.sqlite", policy)
    dispatcher.submit([event(EventKind.OUT_OF_TOLERANCE, 1),
                       event(EventKind.CORRECTION, 2, dx_um=3.0, dy_um=-1.0)])
    deadline = time.monotonic() + 5
    while dispatcher.workers[0].stats.failures < 2:  # the core is retrying: link lost
        assert time.monotonic() < deadline
        time.sleep(0.005)
    peer.start()
    dispatcher.close()  # drains: both delivered once the printer is back
    assert peer.scripts == ["PAUSE", "SET_GCODE_OFFSET X=0.0030 Y=-0.0010"]
    assert [e.kind for e in dispatcher.notices()] == [EventKind.LINK_LOST]


# --- alarm: the drive-voltage part and the process event kinds --------------------------------

DRIVE_SCRIPT = ("SET_GCODE_OFFSET X_ADJUST={dx_mm:.4f} Y_ADJUST={dy_mm:.4f}\n"
                "SET_DRIVE DELTA={d_drive_V:.3f} TOTAL={drive_offset_V:.3f}")


@pytest.fixture
def drive_macro(peer):
    """A gcode_macro SET_DRIVE on the printer; the DELTA values it was run with."""
    deltas = []
    peer.klipper.commands["SET_DRIVE"] = lambda p: deltas.append(float(p["DELTA"]))
    return deltas


def drive_alarm(registry, peer, **settings):
    reg = registry.get("alarm", "moonraker")
    return MoonrakerAlarm(reg.settings(url=peer.url, scripts={"correction": DRIVE_SCRIPT},
                                       **settings), CONTEXT)


def test_the_drive_placeholders_are_rendered_clamped_and_counted_by_the_core(
        registry, peer, drive_macro, outbox):
    alarm = drive_alarm(registry, peer, min_interval_s=0, max_drive_step_V=0.5,
                        max_drive_offset_V=0.8)
    dispatcher, _, _ = through_core(outbox, alarm, [
        correction(1, dx_um=2.0, d_drive_V=0.25, drive_offset_V=7.0),
        correction(2, d_drive_V=3.0),  # cut to 0.5, then to 0.8 in all
        correction(3, d_drive_V=1.0)])
    assert peer.scripts[:2] == [
        "SET_GCODE_OFFSET X_ADJUST=0.0020 Y_ADJUST=0.0000\nSET_DRIVE DELTA=0.250 TOTAL=0.250",
        "SET_GCODE_OFFSET X_ADJUST=0.0000 Y_ADJUST=0.0000\nSET_DRIVE DELTA=0.500 TOTAL=0.750"]
    assert drive_macro == [0.25, 0.5, 0.05]
    assert dispatcher.ledger.load("printer").drive_V == pytest.approx(0.8)


def test_a_drive_correction_whose_answer_was_lost_runs_once_and_is_counted_once(
        registry, peer, drive_macro, outbox):
    alarm = drive_alarm(registry, peer, min_interval_s=0)
    peer.lose_answers = 1  # run by Klipper; its head step, read back, shows it was
    through_core(outbox, alarm, [correction(1, dx_um=1.0, d_drive_V=0.2),
                                 correction(2, d_drive_V=0.1)])
    assert drive_macro == [0.2, 0.1]
    assert peer.scripts[-1].endswith("SET_DRIVE DELTA=0.100 TOTAL=0.300")


@pytest.mark.parametrize("script, dx_um, applied", [
    # an absolute offset beside it does not make the DELTA step safe to run again
    ("SET_GCODE_OFFSET X={offset_x_mm:.4f}\nSET_DRIVE DELTA={d_drive_V:.3f}", 1.0, True),
    (DRIVE_SCRIPT, 0.0, False),  # no head step: the offset read back cannot tell; parked
])
def test_a_drive_step_whose_answer_was_lost_is_never_run_twice(registry, peer, drive_macro,
                                                               outbox, script, dx_um, applied):
    alarm = build(registry, "alarm", url=peer.url, min_interval_s=0,
                  scripts={"correction": script})
    peer.lose_answers = 1
    _, results, _ = through_core(outbox, alarm, [correction(1, dx_um=dx_um, d_drive_V=0.2)])
    assert drive_macro == [0.2] and results[0].applied is applied


def test_a_script_without_drive_placeholders_leaves_the_drive_part_out_and_warns_once(
        registry, peer, outbox, caplog):
    alarm = build(registry, "alarm", url=peer.url, min_interval_s=5.0)
    # The first has nothing the script can carry: not sent, so the second does not wait 5 s.
    dispatcher, results, _ = through_core(outbox, alarm, [
        correction(1, d_drive_V=0.3), correction(2, dx_um=1.0, d_drive_V=0.3)])
    assert peer.scripts == ["SET_GCODE_OFFSET X=0.0010 Y=0.0000"]
    assert [r.applied for r in results] == [False, True]
    assert dispatcher.ledger.load("printer").drive_V == 0.0
    assert caplog.text.count("drive-voltage part") == 1


@pytest.mark.parametrize("scripts, problem", [
    ({"correction": "SET_DRIVE DELTA={d_drive_mV}"}, "unknown placeholder {d_drive_mV}"),
    ({"nozzle_fault": "SET_DRIVE DELTA={d_drive_V}"}, "nozzle_fault: unknown placeholder"),
    ({"correction": "SET_DRIVE DELTA={d_drive_V:d}"}, "{d_drive_V:d}"),
])
def test_drive_placeholders_are_checked_at_load(registry, scripts, problem):
    with pytest.raises(ValidationError) as exc:
        registry.get("alarm", "moonraker").settings(scripts=scripts)
    assert problem in str(exc.value)


def test_by_default_a_nozzle_fault_pauses_and_drift_and_limit_run_nothing(registry, peer):
    alarm = build(registry, "alarm", url=peer.url)
    alarm.deliver(event(EventKind.PROCESS_DRIFT, 1))
    alarm.deliver(event(EventKind.CORRECTION_LIMIT, 2))
    assert peer.scripts == []
    alarm.deliver(event(EventKind.NOZZLE_FAULT, 3))
    assert peer.scripts == ["PAUSE"] and peer.klipper.paused


def test_the_process_event_kinds_run_their_configured_scripts(registry, peer):
    alarm = build(registry, "alarm", url=peer.url,
                  scripts={"process_drift": "M117 drift {cycle:d}",
                           "correction_limit": "M117 limit {cycle:d}"})
    alarm.deliver(event(EventKind.PROCESS_DRIFT, 4))
    alarm.deliver(event(EventKind.CORRECTION_LIMIT, 5))
    assert peer.scripts == ["M117 drift 4", "M117 limit 5"]
