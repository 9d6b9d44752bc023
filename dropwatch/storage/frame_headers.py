"""What a frame file declares before it is decoded, and whether it was cut short.

:func:`inspect` reads a PNG's IHDR, a JPEG's frame header (SOF), a TIFF's first directory or a
BMP's info header: the format, the size, the channels OpenCV will decode it to (``imread`` with
``IMREAD_UNCHANGED``: a palette becomes 3 or 4 channels, grey with alpha 4) and the bits per
sample. A few hundred bytes are read, so a 2 MB file that declares a 16000×16000 16-bit RGBA
image costs what its header costs, not the 2 GB its decoding would. It also finds files cut
short (a PNG without IEND, a JPEG without its end-of-image marker, TIFF or BMP image data past
the end), which decoders would fill with grey rows and a warning on stderr.

Every problem is a :class:`HeaderError` whose message says what is wrong, for the caller to
prefix with the file's name.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import BinaryIO

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SOI, JPEG_EOI = b"\xff\xd8", b"\xff\xd9"
TIFF_SIGNATURES = {b"II*\x00": "<", b"MM\x00*": ">"}
BMP_SIGNATURE = b"BM"
FORMATS = "PNG, JPEG, TIFF or BMP"
JPEG_PADDING = b"\x00\xff\r\n "  # what some writers leave after the end-of-image marker
# Frame headers: SOF0..SOF15 but DHT (C4), JPG (C8) and DAC (CC), which share the range.
JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
JPEG_STANDALONE = frozenset([0x01, *range(0xD0, 0xD8)])  # TEM, RSTn: no length field
PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 4, 6: 4}  # as OpenCV decodes them; +1 with tRNS for 2, 3
TIFF_STRIPS = {273: 279, 324: 325}  # StripOffsets -> StripByteCounts, TileOffsets -> counts
TIFF_SIZES = {3: ("H", 2), 4: ("I", 4), 16: ("Q", 8)}  # SHORT, LONG, LONG8
TIFF_WIDTH, TIFF_HEIGHT, TIFF_BITS, TIFF_PHOTOMETRIC = 256, 257, 258, 262
TIFF_SAMPLES, TIFF_TILE_W, TIFF_TILE_H, TIFF_FORMAT = 277, 322, 323, 339
TIFF_SAMPLE_FORMATS = {2: "signed integer", 3: "floating-point", 5: "complex", 6: "complex"}
BMP_DEPTHS = (1, 4, 8, 16, 24, 32)
BMP_UNCOMPRESSED = (0, 3)  # BI_RGB, BI_BITFIELDS: the data's size follows from the header
# Segments (JPEG) or chunks (PNG) read before the image data: real files have a few dozen; a
# file of millions of empty ones must not cost a scan of millions.
MAX_SEGMENTS = 1000


class HeaderError(ValueError):
    """The file is cut short, corrupt, or declares what no frame can be; the message says
    which, without the file's name."""


@dataclass(frozen=True)
class Declared:
    """What a frame file's header declares."""

    kind: str  # PNG, JPEG, TIFF, BMP
    width_px: int
    height_px: int
    channels: int  # as OpenCV decodes it unchanged
    bits: int  # per sample, as stored (decoded to 8 bits up to 8, to 16 above)
    buffer_bytes: int = 0  # what the decoder allocates besides the image (a TIFF tile)

    @property
    def decoded_bytes(self) -> int:
        sample = 2 if self.bits > 8 else 1
        return self.width_px * self.height_px * self.channels * sample + self.buffer_bytes

    def describe(self) -> str:
        depth = 16 if self.bits > 8 else 8
        return (f"{self.width_px}×{self.height_px} px, {self.channels} channel"
                f"{'s' if self.channels > 1 else ''} of {depth} bits")


def kind_of(head: bytes) -> str | None:
    """The format the first 8 bytes of a file name, or None."""
    if head.startswith(PNG_SIGNATURE):
        return "PNG"
    if head.startswith(JPEG_SOI):
        return "JPEG"
    if head[:4] in TIFF_SIGNATURES:
        return "TIFF"
    if head.startswith(BMP_SIGNATURE):
        return "BMP"
    return None


def inspect(fh: BinaryIO, size: int) -> Declared:
    """The header of the frame file open as ``fh`` (``size`` bytes long), checked: raises
    :class:`HeaderError` for a file of another format, cut short or corrupt."""
    fh.seek(0)
    head = fh.read(8)
    kind = kind_of(head)
    if kind is None:
        raise HeaderError(f"not a {FORMATS} file: it starts with {head[:4]!r}")
    try:
        if kind == "PNG":
            return _png(fh, size)
        if kind == "JPEG":
            return _jpeg(fh, size)
        if kind == "TIFF":
            return _tiff(fh, size, TIFF_SIGNATURES[head[:4]])
        return _bmp(fh, size)
    except struct.error:  # a structure that ends mid-field
        raise HeaderError(f"truncated {kind}") from None


def _size_checked(kind: str, width: int, height: int) -> None:
    if width <= 0 or height <= 0:
        raise HeaderError(f"corrupt {kind}: declares {width}×{height} px")


# --- PNG -----------------------------------------------------------------------------------


def _png(fh: BinaryIO, size: int) -> Declared:
    if size < 8 + 25 + 12:  # signature, IHDR, IEND
        raise HeaderError("truncated PNG")
    length, tag = struct.unpack(">I4s", fh.read(8))
    if (length, tag) != (13, b"IHDR"):
        raise HeaderError("corrupt PNG: its first chunk is not IHDR")
    width, height, depth, colour = struct.unpack(">IIBB", fh.read(10))
    _size_checked("PNG", width, height)
    if depth not in PNG_DEPTHS.get(colour, ()):
        raise HeaderError(f"corrupt PNG: bit depth {depth} with colour type {colour}")
    # libpng prints its own complaint to stderr for every truncated file: checked first.
    fh.seek(-8, 2)
    if fh.read(4) != b"IEND":
        raise HeaderError("truncated PNG: no IEND chunk at the end")
    channels = PNG_CHANNELS[colour]
    if colour in (2, 3) and _png_has_transparency(fh, size):
        channels = 4
    return Declared("PNG", width, height, channels, depth)


def _png_has_transparency(fh: BinaryIO, size: int) -> bool:
    """Whether a tRNS chunk comes before the image data (OpenCV then decodes RGBA)."""
    at = 8 + 25
    for _ in range(MAX_SEGMENTS):
        if at + 8 > size:
            return False
        fh.seek(at)
        length, tag = struct.unpack(">I4s", fh.read(8))
        if tag == b"tRNS":
            return True
        if tag in (b"IDAT", b"IEND"):
            return False
        at += 12 + length
    return True  # too many chunks to look through: count the larger decoding


# --- JPEG ----------------------------------------------------------------------------------


def _jpeg(fh: BinaryIO, size: int) -> Declared:
    # libjpeg decodes a truncated JPEG with a warning and grey rows where the data ended, which
    # would be measured as a whole frame: the file must end with the EOI marker (FFD9).
    fh.seek(max(0, size - 4096))
    if not fh.read().rstrip(JPEG_PADDING).endswith(JPEG_EOI):
        raise HeaderError("truncated JPEG: no end-of-image marker (FFD9) at the end")
    at = 2
    for _ in range(MAX_SEGMENTS):
        if at + 4 > size:
            break
        fh.seek(at)
        prefix, marker = fh.read(2)
        if prefix != 0xFF:
            raise HeaderError(f"corrupt JPEG: no marker at byte {at}")
        if marker == 0xFF:  # fill byte before a marker
            at += 1
            continue
        if marker in JPEG_STANDALONE:
            at += 2
            continue
        if marker in (0xD9, 0xDA):  # EOI, SOS: the image data with no frame header before it
            break
        (length,) = struct.unpack(">H", fh.read(2))
        if length < 2:
            raise HeaderError(f"corrupt JPEG: segment of length {length} at byte {at}")
        if marker in JPEG_SOF:
            precision, height, width, components = struct.unpack(">BHHB", fh.read(6))
            _size_checked("JPEG", width, height)
            if components not in (1, 3, 4):
                raise HeaderError(f"corrupt JPEG: {components} colour components")
            return Declared("JPEG", width, height, 1 if components == 1 else 3, precision)
        at += 2 + length
    raise HeaderError(f"corrupt JPEG: no frame header (SOF) before its image data or in its "
                      f"first {MAX_SEGMENTS} segments")


# --- TIFF ----------------------------------------------------------------------------------


def _tiff(fh: BinaryIO, size: int, order: str) -> Declared:
    """Only the first image (the frame) is read, as OpenCV reads it."""
    fh.seek(4)
    (ifd,) = struct.unpack(order + "I", fh.read(4))
    if ifd < 8 or ifd + 2 > size:
        raise HeaderError(f"truncated TIFF: its directory at byte {ifd} is past the end "
                          f"({size} bytes)")
    fh.seek(ifd)
    (n,) = struct.unpack(order + "H", fh.read(2))
    if n == 0:
        raise HeaderError("corrupt TIFF: empty directory")
    if ifd + 2 + 12 * n > size:
        raise HeaderError("truncated TIFF: its directory is cut short")
    entries = {}
    for _ in range(n):
        tag, typ, count, value = struct.unpack(order + "HHI4s", fh.read(12))
        entries[tag] = (typ, count, value)

    def values(tag: int, default: tuple[int, ...] | None = None) -> tuple[int, ...]:
        if tag not in entries:
            if default is None:
                raise HeaderError(f"corrupt TIFF: no tag {tag}")
            return default
        got = _tiff_values(fh, order, size, *entries[tag])
        if not got:
            raise HeaderError(f"corrupt TIFF: tag {tag} unreadable")
        return got

    _tiff_data_checked(fh, order, size, entries)
    width, height = values(TIFF_WIDTH)[0], values(TIFF_HEIGHT)[0]
    _size_checked("TIFF", width, height)
    samples = values(TIFF_SAMPLES, (1,))[0]
    bits = max(values(TIFF_BITS, (1,)))
    sample_format = values(TIFF_FORMAT, (1,))[0]
    if sample_format in TIFF_SAMPLE_FORMATS:
        raise HeaderError(f"{bits}-bit {TIFF_SAMPLE_FORMATS[sample_format]} samples; frames "
                          "must be 8- or 16-bit unsigned integers")
    if not 1 <= bits <= 16:
        raise HeaderError(f"{bits}-bit samples; frames must be 8- or 16-bit")
    if not 1 <= samples <= 4:
        raise HeaderError(f"{samples} samples per pixel; frames have 1, 3 or 4")
    channels = 1 if samples == 1 else 3 if samples == 3 else 4
    if values(TIFF_PHOTOMETRIC, (1,))[0] not in (0, 1, 2):
        channels = 4  # palette, CMYK, YCbCr…: OpenCV decodes these through RGBA
    buffer_bytes = 0
    if TIFF_TILE_W in entries:  # OpenCV decodes tile by tile into a buffer of one tile
        tile_w, tile_h = values(TIFF_TILE_W)[0], values(TIFF_TILE_H, (1,))[0]
        buffer_bytes = tile_w * tile_h * channels * (2 if bits > 8 else 1)
    return Declared("TIFF", width, height, channels, bits, buffer_bytes)


def _tiff_data_checked(fh: BinaryIO, order: str, size: int, entries: dict) -> None:
    """The image data (strips or tiles) must lie inside the file."""
    for offsets_tag, counts_tag in TIFF_STRIPS.items():
        if offsets_tag not in entries:
            continue
        if counts_tag not in entries:
            raise HeaderError(f"corrupt TIFF: tag {offsets_tag} without its byte counts "
                              f"(tag {counts_tag})")
        offsets, counts = (_tiff_values(fh, order, size, *entries[t])
                           for t in (offsets_tag, counts_tag))
        if offsets is None or counts is None or len(offsets) != len(counts):
            raise HeaderError("corrupt TIFF: unreadable strip or tile table")
        end = max(o + c for o, c in zip(offsets, counts))
        if end > size:
            raise HeaderError(f"truncated TIFF: image data runs to byte {end}, the file has "
                              f"{size}")
        return
    raise HeaderError("corrupt TIFF: no image data (no strip or tile offsets)")


def _tiff_values(fh: BinaryIO, order: str, size: int, typ: int, count: int, value: bytes):
    """The integers of one directory entry (inline, or at the offset it holds); None if its type
    is not an integer type or they lie past the end of the file."""
    if typ not in TIFF_SIZES or count == 0:
        return None
    code, width = TIFF_SIZES[typ]
    nbytes = width * count
    if nbytes <= 4:
        data = value[:nbytes]
    else:
        (at,) = struct.unpack(order + "I", value)
        if at + nbytes > size:
            return None
        here = fh.tell()
        fh.seek(at)
        data = fh.read(nbytes)
        fh.seek(here)
    return struct.unpack(order + code * count, data)


# --- BMP -----------------------------------------------------------------------------------


def _bmp(fh: BinaryIO, size: int) -> Declared:
    fh.seek(10)
    data_at, info_size = struct.unpack("<II", fh.read(8))
    if info_size == 12:  # OS/2 BITMAPCOREHEADER
        width, height, _, bpp = struct.unpack("<HHHH", fh.read(8))
        compression = 0
    elif info_size >= 40:
        width, height, _, bpp, compression = struct.unpack("<iiHHI", fh.read(16))
    else:
        raise HeaderError(f"corrupt BMP: info header of {info_size} bytes")
    height = abs(height)  # negative: stored top row first
    _size_checked("BMP", width, height)
    if bpp not in BMP_DEPTHS:
        raise HeaderError(f"corrupt BMP: {bpp} bits per pixel")
    if compression in BMP_UNCOMPRESSED:
        end = data_at + (width * bpp + 31) // 32 * 4 * height
        if end > size:
            raise HeaderError(f"truncated BMP: image data runs to byte {end}, the file has "
                              f"{size}")
    return Declared("BMP", width, height, 4 if bpp == 32 else 3, 8)
