"""The serial strobe against the controller emulator: exact lines, limits, faults, reconnect."""

from __future__ import annotations

import json
import logging
import math
import time

import pydantic
import pytest

import dropwatch_plugins.serial_strobe as plugin
from dropwatch.roles import Strobe

CONNECT = b"V\nL 100\n"


def test_connect_identifies_the_controller_and_sends_the_camera_lead(make_strobe, controller):
    strobe = make_strobe(camera_lead_us=150)
    assert isinstance(strobe, Strobe)
    assert bytes(controller.received) == b"V\nL 150\n"
    assert strobe.firmware == "1.0.0"
    assert controller.values["L"] == 150


def test_set_timing_sends_only_what_changed(make_strobe, controller):
    strobe = make_strobe()
    strobe.set_timing(400, 2)
    strobe.set_timing(400.0, 2.0)
    strobe.set_timing(700, 2)
    assert bytes(controller.received) == CONNECT + b"D 400\nW 2\nD 700\n"
    assert controller.values == {"D": 700, "W": 2, "L": 100}


def test_fire_jets_and_flashes_at_the_set_timing(make_strobe, controller):
    strobe = make_strobe()
    strobe.set_timing(550, 3)
    strobe.fire()
    assert bytes(controller.received).endswith(b"W 3\nF\n")
    assert controller.flashes == [("fire", 550, 3, 100)]


def test_arm_flashes_on_the_printers_pulse_once(make_strobe, controller):
    strobe = make_strobe()
    strobe.set_timing(400, 2)
    strobe.arm()
    assert controller.armed and bytes(controller.received).endswith(b"W 2\nA\n")
    controller.jet()
    controller.jet()  # not armed any more: no second flash
    assert controller.flashes == [("arm", 400, 2, 100)]
    assert strobe.report() == {"D": 400, "W": 2, "L": 100, "ARMED": 0, "COUNT": 1, "LATE": 0}


@pytest.mark.parametrize("delay, width", [(-1, 2), (20001, 2), (400, 0), (400, 101),
                                          (400.5, 2), (400, 2.5), (math.nan, 2),
                                          (math.inf, 2), (True, 2), ("400", 2)])
def test_a_timing_out_of_range_or_between_whole_us_is_refused_unsent(make_strobe, controller,
                                                                     delay, width):
    strobe = make_strobe()
    with pytest.raises(ValueError, match="delay_us|pulse_width_us"):
        strobe.set_timing(delay, width)
    strobe.fire()  # and the last good timing (the controller's default) is still in force
    assert bytes(controller.received) == CONNECT + b"F\n"


@pytest.mark.parametrize("delay, width", [(0, 1), (20000, 100)])
def test_the_limits_are_inclusive_on_both_sides(make_strobe, controller, delay, width):
    strobe = make_strobe()
    strobe.set_timing(delay, width)
    strobe.fire()
    assert controller.flashes == [("fire", delay, width, 100)]


def test_a_refusal_by_the_controller_is_a_value_error_and_not_retried(make_strobe, controller,
                                                                     monkeypatch):
    strobe = make_strobe()
    monkeypatch.setattr(plugin, "DELAY_MAX_US", 30000)  # as if the plugin had drifted
    with pytest.raises(ValueError, match=r"refused 'D 25000': ERR 3 out of range 0\.\.20000"):
        strobe.set_timing(25000, 2)
    strobe.fire()
    assert bytes(controller.received) == CONNECT + b"D 25000\nF\n"


def test_a_corrupted_reply_drops_the_link_and_the_settings_are_sent_again(make_strobe,
                                                                          controller):
    strobe = make_strobe()
    strobe.set_timing(400, 2)
    controller.corrupt = 3  # "OK FIRED" → "OK BIRED"
    with pytest.raises(ConnectionError, match="garbled reply to 'F'"):
        strobe.fire()
    controller.received.clear()
    strobe.fire()
    assert bytes(controller.received) == b"V\nL 100\nD 400\nW 2\nF\n"


def test_an_echo_that_differs_from_what_was_sent_is_caught(make_strobe, controller):
    strobe = make_strobe()
    controller.corrupt = 5  # "OK D=400" → "OK D=000"
    with pytest.raises(ConnectionError, match="sent 'D 400' but the controller holds"):
        strobe.set_timing(400, 2)


def test_no_reply_times_out_naming_the_port_then_recovers(make_strobe, controller, peer):
    strobe = make_strobe(timeout_s=0.3)
    controller.mute = True
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match=f"{peer.port}: no reply to 'F'"):
        strobe.fire()
    assert 0.25 <= time.monotonic() - t0 < 1.0
    controller.mute = False
    strobe.fire()  # a controller that did not answer is reset: the port is reopened
    assert bytes(controller.received) == CONNECT + b"F\n" + CONNECT + b"F\n"
    assert len(controller.flashes) == 2


def test_a_late_reply_is_not_taken_for_the_next_commands(make_strobe, controller):
    strobe = make_strobe(timeout_s=0.2)
    controller.hold = True
    with pytest.raises(TimeoutError, match="no reply to 'F'"):
        strobe.fire()
    strobe.fire()  # its reply comes after the late one
    assert strobe.report()["COUNT"] == 2


def test_bytes_nobody_asked_for_are_not_taken_for_a_reply(make_strobe, controller, peer):
    strobe = make_strobe()
    peer.send(b"OK D=1 W=1 L=1 ARMED=1 COUNT=99 LATE=0\r\n")
    time.sleep(0.05)
    assert strobe.report()["COUNT"] == 0


def test_reconnects_after_the_cable_is_pulled(make_strobe, controller, peer):
    strobe = make_strobe()
    strobe.set_timing(400, 2)
    peer.hangup()
    with pytest.raises(ConnectionError, match=str(peer.port)):
        strobe.fire()
    with pytest.raises(ConnectionError, match="cannot open"):
        strobe.arm()  # still unplugged
    peer.reopen()
    controller.received.clear()
    strobe.fire()
    assert bytes(controller.received) == b"V\nL 100\nD 400\nW 2\nF\n"


@pytest.mark.parametrize("identity, message", [
    (b"Grbl 1.1h ['$' for help]", "no dropwatch strobe controller answered"),
    (b"OK DROPSTROBE PROTO=2 FW=2.0.0", "speaks protocol 2")])
def test_another_device_or_protocol_is_refused_at_start(make_strobe, controller, identity,
                                                        message):
    controller.identity = identity
    with pytest.raises(ConnectionError, match=message):
        make_strobe(timeout_s=0.2)


def test_a_late_flash_is_logged(make_strobe, controller, caplog):
    strobe = make_strobe()
    controller.late = True
    with caplog.at_level(logging.WARNING, logger=plugin.__name__):
        strobe.fire()
        strobe.fire()  # on time: no new warning
    assert [r.message for r in caplog.records if "late" in r.message] == [
        f"serial strobe {strobe.s.port}: 1 late flash(es) so far: the camera trigger or the LED "
        "came > 4 µs after its time"]


def test_close_disarms(make_strobe, controller):
    strobe = make_strobe()
    strobe.arm()
    strobe.close()
    assert not controller.armed and bytes(controller.received).endswith(b"A\nX\n")


def test_waits_for_the_board_to_boot_before_talking(make_strobe, controller):
    t0 = time.monotonic()
    make_strobe(reset_wait_s=0.3)
    assert time.monotonic() - t0 >= 0.3


@pytest.mark.parametrize("bad", [{"camera_lead_us": 5001}, {"camera_lead_us": -1},
                                 {"timeout_s": 0}, {"reset_wait_s": -1}])
def test_bad_settings_are_rejected(registry, bad):
    with pytest.raises(pydantic.ValidationError):
        registry.get("strobe", "serial").settings(port="/dev/null", **bad)


def test_the_docs_list_every_setting_with_its_default(repo_root):
    text = (repo_root / "docs" / "plugins" / "serial_strobe.md").read_text()
    for name, field in plugin.SerialStrobeSettings.model_fields.items():
        shown = "" if field.is_required() else " " + json.dumps(field.get_default())
        assert f"\n  {name}:{shown}\n" in text, name


def test_in_fire_mode_the_flash_count_is_the_fire_replys_at_no_extra_cost(make_strobe,
                                                                        controller):
    strobe = make_strobe()
    assert strobe.flash_count() is None  # nothing flashed on this link yet
    strobe.set_timing(400, 2)
    for n in (1, 2, 3):
        strobe.fire()
        assert strobe.flash_count() == n == controller.count
    assert bytes(controller.received) == CONNECT + b"D 400\nW 2\nF\nF\nF\n"  # no R sent


def test_in_arm_mode_the_count_is_asked_once_every_count_every_arms(make_strobe, controller):
    strobe = make_strobe(count_every_arms=3)
    strobe.set_timing(400, 2)
    counts = []
    for _ in range(6):
        strobe.arm()
        controller.jet()  # the printer's pulse fires the flash after the arm was answered
        counts.append(strobe.flash_count())
    assert counts == [None, None, 3, None, None, 6]
    sent = bytes(controller.received)
    assert sent.count(b"R\n") == 2 and sent.count(b"A\n") == 6


def test_a_reconnect_restarts_the_count_from_the_controllers_reset(make_strobe, controller,
                                                                   peer):
    strobe = make_strobe()
    strobe.fire()
    strobe.fire()
    assert strobe.flash_count() == 2
    controller.mute = True
    with pytest.raises(TimeoutError):
        strobe.fire()
    assert strobe.flash_count() is None  # unknown once the link is gone
    controller.mute = False
    controller.count = 0  # opening the port resets an Uno: COUNT=0
    strobe.fire()
    assert strobe.flash_count() == 1
