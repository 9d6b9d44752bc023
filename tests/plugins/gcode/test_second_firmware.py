"""The gcode stage and link against a G-code implementation the project did not write: OctoPrint's
virtual printer (OctoPrint 1.11.8, ``octoprint/plugins/virtual_printer/virtual.py``), through a
real pty (see tests/emulators/octoprint_virtual.py for how it is installed and run).

What it checks as Marlin does: line numbers (``N`` must be last + 1, M110 sets it), the XOR
checksum of every numbered line, ``Resend:`` after a bad line. What it simulates on purpose, at
fixed line numbers (its shipped ``simulated_errors``: 100 resend, 105 resend whose answer is
lost, 110 a line error without resend request, 115 checksum mismatch), and that its errors read
``Error: Checksum mismatch`` rather than Marlin's ``…, Last Line: n``. Where it is not Marlin:
M114 is answered on the ok line (``ok X:… Y:…``), in str(float) digits; M206 takes no negative
values and keeps two decimals at most (its ``_parse_eeprom_params``); M206 with words reports
nothing; there is no G10 (the RRF offset) and no M0.
"""

import os
from pathlib import Path

import pytest

from dropwatch import RigContext
from dropwatch.types import Polarity, ViewRect
from dropwatch_plugins.gcode.link import GcodeLink
from dropwatch_plugins.gcode.offset_readback import parse_offset, read_offset
from dropwatch_plugins.gcode.protocol import frame
from emulators import octoprint_virtual

FAST = {"connect_delay_s": 0.0, "timeout_s": 1.0}
NO_ERRORS = {"simulated_errors": []}  # its shipped ones are tested in their own test


@pytest.fixture(scope="session")
def octoprint_folder():
    try:
        return octoprint_virtual.install()
    except RuntimeError as exc:
        why = (f"OctoPrint {octoprint_virtual.VERSION}'s virtual printer is not installed and "
               f"could not be installed into {octoprint_virtual.cache_root()}: {exc}")
        if os.environ.get("CI"):  # CI must test against it, not skip it quietly
            pytest.fail(why)
        pytest.skip(why)


@pytest.fixture(scope="module")
def octoprint(octoprint_folder, tmp_path_factory):
    process = octoprint_virtual.VirtualPrinterProcess(octoprint_folder,
                                                      tmp_path_factory.mktemp("octoprint"))
    yield process
    process.close()


@pytest.fixture
def printer(octoprint, tmp_path):
    """printer(**settings) → the process, with a new virtual printer on ``printer.port``."""
    def open_(**settings):
        octoprint.port = octoprint.open(tmp_path / "ttyVIRTUAL", **settings)
        return octoprint
    return open_


@pytest.fixture
def closing():
    """closing(obj) → obj, closed after the test."""
    objs = []
    yield lambda obj: objs.append(obj) or obj
    for obj in reversed(objs):
        obj.close()


def make_stage(registry, port, **overrides):
    reg = registry.get("stage", "gcode")
    context = RigContext(polarity=Polarity.DARK, config_dir=Path("."),
                         views=(ViewRect("real", 0, 0, 8, 6), ViewRect("mirror", 8, 0, 8, 6)))
    return reg.factory(reg.settings(port=port, **{**FAST, **overrides}), context)


def echoes(responses):
    return [line for r in responses for line in r.lines if line.startswith("echo:step")]


def test_stage_moves_settles_and_reads_its_position_back(printer, registry, closing):
    vp = printer(**NO_ERRORS)
    stage = closing(make_stage(registry, vp.port, feedrate_mm_min=3000.0))
    stage.move_to(1000.0, 2000.0, 500.0)
    stage.wait_settled(5.0)
    assert stage.position_um() == pytest.approx((1000.0, 2000.0, 500.0))
    stage.move_to(1234.5, -20.4, 0.0)  # M114 answers "ok X:1.2345 Y:-0.0204 Z:0.0 …"
    stage.wait_settled(5.0)
    assert stage.position_um() == pytest.approx((1234.5, -20.4, 0.0))
    state = vp.state()
    assert (state["x"], state["y"], state["z"], state["relative"]) == (1.2345, -0.0204, 0.0,
                                                                       False)  # G90 taken


def test_every_line_carries_the_number_and_checksum_it_expects(printer, registry, closing):
    vp = printer(**NO_ERRORS)
    stage = closing(make_stage(registry, vp.port))
    stage.move_to(100.0, 0.0, 0.0)
    stage.wait_settled(5.0)
    stage.position_um()
    sent = ["M110 N0", "G90", "G1 X0.1000 Y0.0000 Z0.0000 F600", "M400", "M114"]
    assert vp.state()["received"] == [frame(c, n).decode().rstrip() for n, c in enumerate(sent)]
    assert vp.state()["last_n"] == 4  # it took every line: none asked for again


def test_its_simulated_resend_and_checksum_errors_are_answered(printer, closing):
    # Line 3: "Error: Missing checksum", "Resend:3", ok; line 5: "Error: Checksum mismatch",
    # "Resend:5", ok. Not Marlin's "Last Line" wording, still no refusal of the command.
    vp = printer(simulated_errors=["3:resend", "5:checksum_mismatch"])
    link = closing(GcodeLink(vp.port))
    responses = [link.command(f"M117 step {i}", timeout_s=1.0) for i in range(1, 8)]
    assert echoes(responses) == [f"echo:step {i}" for i in range(1, 8)]  # each ran once
    assert all(not r.errors for r in responses)
    received = vp.state()["received"]
    assert [line.split()[0] for line in received] == ["N0", "N1", "N2", "N3", "N3", "N4", "N5",
                                                      "N5", "N6", "N7"]


def test_a_line_garbled_on_the_way_is_caught_by_its_checksum_and_resent(printer, registry,
                                                                        closing):
    vp = printer(**NO_ERRORS)
    stage = closing(make_stage(registry, vp.port))
    stage.move_to(0.0, 0.0, 0.0)
    vp.corrupt_next()
    stage.move_to(1500.0, 0.0, 0.0)
    stage.wait_settled(5.0)
    garbled, resent = vp.state()["received"][-3:-1]
    assert garbled != resent and resent == frame("G1 X1.5000 Y0.0000 Z0.0000 F600",
                                                 3).decode().rstrip()
    assert stage.position_um() == pytest.approx((1500.0, 0.0, 0.0))


def test_a_resend_whose_answer_is_lost_times_out_then_the_link_recovers(printer, closing):
    # Line 3: Resend:3 and ok, then its resend of line 3 is swallowed (never run, never
    # answered): the command is reported failed, not taken as done.
    vp = printer(simulated_errors=["3:resend_with_timeout"])
    link = closing(GcodeLink(vp.port))
    link.command("M117 step 1", timeout_s=0.8)
    link.command("M117 step 2", timeout_s=0.8)
    with pytest.raises(TimeoutError, match="'M117 step 3' \\(line 3\\)"):
        link.command("M117 step 3", timeout_s=0.8)
    again = link.command("M117 step 3", timeout_s=0.8)  # reconnects: M110 N0, then line 1
    assert echoes([again]) == ["echo:step 3"]
    assert vp.state()["received"][-2:] == ["N0 M110 N0*125",
                                           frame("M117 step 3", 1).decode().rstrip()]


def test_a_line_error_without_a_resend_request_is_resent_from_its_last_line(printer, closing):
    # Line 3: "Error: No Line Number with checksum, Last Line: 2" and nothing else; OctoPrint's
    # host pushes on, which draws a resend; the link resends line 3 after a grace instead.
    vp = printer(simulated_errors=["3:missing_lineno"])
    link = closing(GcodeLink(vp.port))
    responses = [link.command(f"M117 step {i}", timeout_s=1.0) for i in range(1, 6)]
    assert echoes(responses) == [f"echo:step {i}" for i in range(1, 6)]
    assert [line.split()[0] for line in vp.state()["received"]] == [
        "N0", "N1", "N2", "N3", "N3", "N4", "N5"]


def test_its_shipped_error_simulation_over_a_hundred_lines(printer, closing):
    vp = printer()  # simulated_errors as OctoPrint ships them: 100, 105, 110, 115
    link = closing(GcodeLink(vp.port))
    ran, failed = [], []
    for i in range(1, 106):
        try:
            ran.append(link.command(f"M117 step {i}", timeout_s=0.8))
        except TimeoutError:
            failed.append(i)
    # 100 is resent and runs; 105's resend is swallowed: reported, and the link starts over
    # from M110 N0 (so 110 and 115 come only a hundred lines later; tested above one by one).
    assert failed == [105]
    assert echoes(ran) == [f"echo:step {i}" for i in range(1, 105)]


def test_alarm_style_commands_get_their_ok(printer, closing):
    vp = printer(**NO_ERRORS)
    link = closing(GcodeLink(vp.port))
    shown = link.command("M117 dropwatch: out_of_tolerance in cycle 7", timeout_s=1.0)
    assert shown.lines == ["echo:dropwatch: out_of_tolerance in cycle 7", "ok"]
    assert link.command("M25", timeout_s=1.0).lines == ["ok"]  # pause (its SD print)
    assert not shown.errors and vp.state()["last_n"] == 2


def test_home_offset_written_and_read_back_through_m503(printer, closing):
    vp = printer(**NO_ERRORS)
    link = closing(GcodeLink(vp.port))
    assert read_offset(link, "marlin", 0, timeout_s=1.0).offset_um == pytest.approx(
        {"X": 0.0, "Y": 0.0, "Z": 0.0})
    link.command("M206 X0.01 Y0.02 Z0.35", timeout_s=1.0)
    report = read_offset(link, "marlin", 0, timeout_s=1.0)  # "echo: M206 X0.01 Y0.02 Z0.35"
    assert report.offset_um == pytest.approx({"X": 10.0, "Y": 20.0, "Z": 350.0})
    assert report.resolution_um == pytest.approx(5.0)
    bare = link.command("M206", timeout_s=1.0).lines  # its bare M206 reports too
    assert parse_offset("marlin", bare).offset_um == report.offset_um
    # What the printer holds, not what was sent, is what the readback gives: this printer keeps
    # two decimals of "M206 X0.0150" and drops a negative value altogether.
    link.command("M206 X0.0150 Y-0.0050", timeout_s=1.0)
    assert vp.state()["home_offset"] == {"X": 0.01, "Y": 0.02, "Z": 0.35}
    assert read_offset(link, "marlin", 0, timeout_s=1.0).offset_um == pytest.approx(
        {"X": 10.0, "Y": 20.0, "Z": 350.0})
