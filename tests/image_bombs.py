"""Frame files that declare more than they hold: a few hundred bytes whose header claims an image
of gigabytes, for the tests that such a file is refused before it is decoded."""

import struct
import zlib


def chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))


def declaring_png(path, width: int, height: int, depth: int, colour: int) -> None:
    """A well-formed PNG (IHDR, a short IDAT, IEND) whose IHDR declares ``width``×``height``
    px of ``depth`` bits, PNG colour type ``colour`` (0 grey, 2 RGB, 6 RGBA…)."""
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                     + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))
