"""Resend cases the Marlin emulator does not produce, against scripted firmware on a pty."""

import pytest

from dropwatch_plugins.gcode.link import GcodeLink
from emulators.pty_peer import PtyPeer


class Scripted:
    """Answers each line with the next scripted reply (one reply per line received)."""

    def __init__(self, *replies: str) -> None:
        self.replies, self.received = list(replies), []
        self._rx = b""

    def feed(self, data: bytes) -> bytes:
        self._rx += data
        out = b""
        while b"\n" in self._rx:
            line, self._rx = self._rx.split(b"\n", 1)
            self.received.append(line)
            out += (self.replies.pop(0) if self.replies else "ok\n").encode()
        return out


@pytest.fixture
def run(tmp_path):
    peers = []

    def make(device):
        peers.append(PtyPeer(device, link=tmp_path / "ttyFW"))
        return GcodeLink(peers[-1].port)

    yield make
    for p in peers:
        p.close()


def test_rs_without_ok_is_resent_after_a_grace(run):
    fw = Scripted("ok\n", "rs 1\n")  # RRF/Repetier style: no ok follows the request
    link = run(fw)
    link.command("G4 P0", timeout_s=2.0)
    # "N1 G4 P0" by hand: 4E^31^20^47^34^20^50^30 = 0x6C = 108.
    assert fw.received == [b"N0 M110 N0*125", b"N1 G4 P0*108", b"N1 G4 P0*108"]
    link.close()


def test_a_resend_of_the_next_line_means_this_one_arrived(run):
    # Older Marlin answers a duplicate like this: it has line 1, wants 2.
    fw = Scripted("ok\n", "Error:Line Number is not Last Line Number+1, Last Line: 1\n"
                          "Resend: 2\nok\n")
    link = run(fw)
    link.command("M25", timeout_s=2.0)
    link.command("M24", timeout_s=2.0)
    # By hand: "N1 M25" = 4E^31^20^4D^32^35 = 0x15 = 21; "N2 M24" = 4E^32^20^4D^32^34 = 23.
    assert fw.received == [b"N0 M110 N0*125", b"N1 M25*21", b"N2 M24*23"]
    link.close()


def test_a_resend_of_an_unknown_line_is_a_connection_error(run):
    fw = Scripted("ok\n", "Resend: 7\nok\n")
    link = run(fw)
    with pytest.raises(ConnectionError, match="resend line 7"):
        link.command("M25", timeout_s=2.0)


def test_a_line_error_with_no_resend_request_resends_after_its_last_line(run):
    # OctoPrint's virtual printer's "missing_lineno": the complaint alone, no Resend, no ok.
    fw = Scripted("ok\n", "ok\n", "Error: No Line Number with checksum, Last Line: 1\n")
    link = run(fw)
    link.command("M25", timeout_s=2.0)
    response = link.command("M24", timeout_s=2.0)
    assert fw.received == [b"N0 M110 N0*125", b"N1 M25*21", b"N2 M24*23", b"N2 M24*23"]
    assert response.errors == [] and response.lines == ["ok"]
    link.close()
