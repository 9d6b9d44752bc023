"""What the serial plugins (strobe, stage, G-code link) share about their port."""

from __future__ import annotations

import serial


def close_quietly(port: serial.Serial | None) -> None:
    """Close a port that may already be gone (unplugged, reset): a link being dropped has
    nothing left to report, and the next call reopens it."""
    if port is not None:
        try:
            port.close()
        except (serial.SerialException, OSError):
            pass
