"""Aravis's own simulated GigE Vision camera (``arv-fake-gv-camera-0.8``), started on loopback
with a serial number of our own, so the tests know they talk to the camera they started."""

from __future__ import annotations

import shutil
import socket
import struct
import subprocess
import time
from pathlib import Path

import pytest

from dropwatch.api import ViewRect

FAKE = "arv-fake-gv-camera-0.8"
ADDRESS, GVCP_PORT = "127.0.0.1", 3956
SERIAL = "DWTEST01"


def missing() -> str | None:
    """What the tests against the fake camera lack, and how to install it; None: nothing."""
    if shutil.which(FAKE) is None:
        return f"{FAKE} is not installed: apt install aravis-tools"
    try:
        import gi
    except ImportError:
        return "PyGObject (gi) is not installed: pip install 'dropwatch[aravis]'"
    try:
        gi.require_version("Aravis", "0.8")
    except ValueError:
        return "the Aravis 0.8 typelib is not installed: apt install gir1.2-aravis-0.8"
    return None


def discover(timeout_s: float = 0.2) -> str | None:
    """The serial number of the GigE Vision device answering a GVCP discovery on loopback, or
    None (a raw DISCOVERY_CMD: asks nothing of the camera and takes no control of it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.sendto(struct.pack(">BBHHH", 0x42, 0x01, 0x0002, 0, 1), (ADDRESS, GVCP_PORT))
        try:
            data = s.recv(1024)
        except (TimeoutError, ConnectionRefusedError):
            return None
    return data[8 + 0xD8:8 + 0xD8 + 16].rstrip(b"\0").decode()  # bootstrap serial number


class FakeCamera:
    """One arv-fake-gv-camera-0.8 process; kill() and start() again as a test needs."""

    def __init__(self, log_path: Path) -> None:
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        other = discover()
        if other is not None:
            pytest.fail(f"UDP port {GVCP_PORT} on {ADDRESS} is taken: a GigE Vision device with "
                        f"serial {other!r} answers there (another {FAKE}?); stop it first")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((ADDRESS, GVCP_PORT))
            except OSError as exc:
                pytest.fail(f"UDP port {GVCP_PORT} on {ADDRESS} is taken ({exc}); {FAKE} needs "
                            "it")
        self.proc = subprocess.Popen([FAKE, "-i", ADDRESS, "-s", SERIAL],
                                     stdout=self.log_path.open("ab"), stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 10
        while (serial := discover()) != SERIAL:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.kill()
                pytest.fail(f"{FAKE} did not answer on {ADDRESS} (got {serial!r}); its "
                            f"output: {self.log_path.read_text()[-500:]}")
            time.sleep(0.05)

    def kill(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(5)
            self.proc = None


VIEWS = (ViewRect("real", 16, 100, 200, 240), ViewRect("mirror", 240, 120, 200, 240))
