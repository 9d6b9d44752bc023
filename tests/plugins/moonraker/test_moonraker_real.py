"""The moonraker stage and alarm through the real Moonraker server (a subprocess, see conftest),
with the Klippy API emulator behind it: what they send is what reached Klipper's socket."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from dropwatch import RigContext
from dropwatch.monitor.alarm_delivery import DeliveryPolicy, Dispatcher
from correction_harness import correction, through_core
from dropwatch.types import Event, EventKind, Polarity, TargetRefused
from dropwatch_plugins.moonraker_http import KlippyUnavailable, MoonrakerError

from emulators.klippy_api import Printer

CONTEXT = RigContext(polarity=Polarity.DARK, views=(), config_dir=Path("."))


def build(registry, role, url, **settings):
    reg = registry.get(role, "moonraker")
    return reg.factory(reg.settings.model_validate({"url": url, **settings}), CONTEXT)


def event(kind, n=0, **details):
    return Event(kind, cycle=n, t_s=float(n), message="test",
                 details={"event_id": f"{kind.value}-{n}", **details})


def test_moonraker_started_clean_and_subscribed_as_it_does_with_klipper(real_moonraker, klippy):
    info = real_moonraker.info()
    assert info["moonraker_version"].startswith("0.11")
    assert info["klippy_connected"] and info["failed_components"] == []
    assert info["warnings"] == []
    # Moonraker's own start-up calls, answered as webhooks.py answers them
    assert {"info", "list_endpoints", "objects/list", "objects/subscribe",
            "gcode/subscribe_output", "register_remote_method"} <= set(klippy.methods)


# --- stage ---------------------------------------------------------------------------------


def test_stage_moves_and_reads_its_position_back(registry, real_moonraker, klippy):
    stage = build(registry, "stage", real_moonraker.url, speed_mm_s=10)
    stage.move_to(1500.0, 2000.2, 3000.0)
    stage.wait_settled(5.0)
    assert klippy.scripts == ["G90\nG1 X1.5000 Y2.0002 Z3.0000 F600", "M400"]
    assert klippy.printer.toolhead_position[:3] == pytest.approx([1.5, 2.0002, 3.0])
    assert stage.position_um() == pytest.approx((1500.0, 2000.2, 3000.0))


def test_toolhead_position_includes_the_gcode_offset_and_gcode_position_does_not(
        registry, real_moonraker, klippy):
    toolhead = build(registry, "stage", real_moonraker.url)
    gcode = build(registry, "stage", real_moonraker.url, position_source="gcode_move")
    toolhead.client.script("SET_GCODE_OFFSET X=0.01")
    toolhead.move_to(1000.0, 0.0, 0.0)
    assert toolhead.position_um() == pytest.approx((1010.0, 0.0, 0.0))
    assert gcode.position_um() == pytest.approx((1000.0, 0.0, 0.0))


def test_klipper_errors_come_back_with_klippers_message(registry, real_moonraker, klippy):
    klippy.reset(Printer(homed=False))
    stage = build(registry, "stage", real_moonraker.url)
    with pytest.raises(MoonrakerError, match=r"^Must home axis first: 1\.000 0\.000") as exc:
        stage.move_to(1000.0, 0.0, 0.0)
    assert exc.value.code == 400 and not isinstance(exc.value, ConnectionError)
    assert stage.position_um() == (0.0, 0.0, 0.0)  # the refused move did not happen
    assert "!! Must home axis first: 1.000 0.000 0.000 [0.000]" in klippy.printer.console


# --- alarm ---------------------------------------------------------------------------------


def test_out_of_tolerance_pauses_the_printer(registry, real_moonraker, klippy):
    alarm = build(registry, "alarm", real_moonraker.url)
    alarm.deliver(event(EventKind.OUT_OF_TOLERANCE, 1))
    assert klippy.scripts == ["PAUSE"]
    status = alarm.client.query({"pause_resume": ["is_paused"], "print_stats": ["state"]})
    assert status == {"pause_resume": {"is_paused": True}, "print_stats": {"state": "paused"}}


def test_a_misspelt_command_is_caught_against_gcode_commands(registry, real_moonraker, klippy):
    with pytest.raises(ValueError, match="PAUS is not a G-code command.*did you mean PAUSE"):
        build(registry, "alarm", real_moonraker.url, scripts={"out_of_tolerance": "PAUS"})
    # Unchecked, Klipper takes it with "ok" and only prints a console line: the check is needed.
    alarm = build(registry, "alarm", real_moonraker.url, scripts={"out_of_tolerance": "PAUS"},
                  check_commands=False)
    alarm.deliver(event(EventKind.OUT_OF_TOLERANCE, 2))
    assert klippy.scripts == ["PAUS"] and not klippy.printer.paused
    store = alarm.client.request("GET", "/server/gcode_store")["gcode_store"]
    assert {"message": '// Unknown command:"PAUS"', "type": "response"} in [
        {k: line[k] for k in ("message", "type")} for line in store]


def test_a_correction_sets_the_gcode_offset(registry, real_moonraker, klippy, tmp_path):
    klippy.printer.homing_position[:2] = [0.010, 0.0]  # the printer's own offset: the base
    alarm = build(registry, "alarm", real_moonraker.url, min_interval_s=0)
    d, results, _ = through_core(tmp_path / "o.sqlite", alarm, [
        correction(3, dx_um=2.0, dy_um=-1.0), correction(4, dx_um=1.0)])
    # What reached Klipper: the absolute offset from the base read back, then one step more
    assert klippy.scripts == ["SET_GCODE_OFFSET X=0.0120 Y=-0.0010",
                              "SET_GCODE_OFFSET X=0.0130 Y=-0.0010"]
    assert klippy.homing_origin() == pytest.approx([0.013, -0.001, 0.0])
    status = alarm.client.query({"gcode_move": ["homing_origin"]})
    assert status["gcode_move"]["homing_origin"][:3] == pytest.approx([0.013, -0.001, 0.0])
    assert [r.applied for r in results] == [True, True]
    assert d.ledger.load("printer").total_um == pytest.approx((3.0, -1.0, 0.0))


def test_set_gcode_offset_absolute_adjust_and_move_as_klipper_does(real_moonraker, klippy):
    client = real_moonraker.client
    client.script("G1 X10 Y10 Z1")
    client.script("SET_GCODE_OFFSET X=0.5 Y=0.2\nSET_GCODE_OFFSET X_ADJUST=0.1 Y=-0.3")
    assert klippy.homing_origin() == pytest.approx([0.6, -0.3, 0.0])
    client.script("SET_GCODE_OFFSET Z_ADJUST=0.05 MOVE=1")  # moves the head by the change
    status = client.query({"toolhead": ["position"], "gcode_move": ["gcode_position"]})
    assert status["toolhead"]["position"][:3] == pytest.approx([10.0, 10.0, 1.05])
    assert status["gcode_move"]["gcode_position"][:3] == pytest.approx([9.4, 10.3, 1.0])
    client.script("G1 X10 Y10")  # a G1 after it lands at the position plus the offset
    assert klippy.printer.toolhead_position[:2] == pytest.approx([10.6, 9.7])


def test_a_refused_script_is_an_error_not_a_link_problem(registry, real_moonraker, klippy):
    alarm = build(registry, "alarm", real_moonraker.url)
    klippy.printer.fail["PAUSE"] = "Print is not running"
    with pytest.raises(TargetRefused, match="Print is not running") as exc:
        alarm.deliver(event(EventKind.OUT_OF_TOLERANCE, 4))
    assert not isinstance(exc.value, ConnectionError)  # parked, not retried as a lost link


def test_api_key_header(registry, real_moonraker, klippy):
    key = real_moonraker.client.request("GET", "/access/api_key")  # a trusted client may ask
    with pytest.raises(MoonrakerError, match="^Unauthorized") as exc:
        build(registry, "stage", real_moonraker.url, api_key="wrong").position_um()
    assert exc.value.code == 401
    assert build(registry, "stage", real_moonraker.url, api_key=key).position_um() == (0, 0, 0)


# --- Klippy down and back --------------------------------------------------------------------


def test_klippy_down_is_a_link_problem_and_the_core_delivers_once_it_is_back(
        registry, real_moonraker, klippy, tmp_path):
    alarm = build(registry, "alarm", real_moonraker.url)
    klippy.stop()
    real_moonraker.wait_klippy("disconnected", timeout_s=5)
    with pytest.raises(KlippyUnavailable, match="Klippy Host not connected") as exc:
        alarm.deliver(event(EventKind.OUT_OF_TOLERANCE, 5))
    assert isinstance(exc.value, ConnectionError) and exc.value.code == 503

    policy = DeliveryPolicy(backoff_initial_s=0.05, backoff_max_s=0.2, drain_timeout_s=10)
    dispatcher = Dispatcher([("printer", alarm)], tmp_path / "outbox.sqlite", policy)
    dispatcher.submit([event(EventKind.OUT_OF_TOLERANCE, 6)])
    deadline = time.monotonic() + 5
    while dispatcher.workers[0].stats.failures < 2:  # the core is retrying: link lost
        assert time.monotonic() < deadline
        time.sleep(0.01)
    klippy.start()  # Moonraker finds the socket again within its 0.25 s poll
    dispatcher.close()  # drains: delivered once Moonraker is connected to Klippy again
    assert dispatcher.workers[0].stats.delivered == 1
    assert klippy.scripts == ["PAUSE"]
    assert [e.kind for e in dispatcher.notices()] == [EventKind.LINK_LOST]
