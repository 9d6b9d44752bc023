"""Mutations of the files dropwatch reads, drawn by hypothesis: at the YAML level (a value
replaced by NaN, inf, -1, a huge number, a string, a list…; a key deleted, duplicated or
renamed; a node shared through an alias, or an alias bomb), at the byte level (flipped,
truncated or inserted bytes, other encodings), in CSV cells, and in PNG frames.

Each mutation returns the mutated bytes and a short description of what it did, which a failure
report shows beside an excerpt of the input.
"""

from __future__ import annotations

import copy
import csv
import functools
import io
import struct
import zlib

import yaml
from hypothesis import strategies as st

NAN, INF = float("nan"), float("inf")
DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml's: the same text, faster
LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def dump(data) -> str:
    return yaml.dump(data, Dumper=DUMPER, sort_keys=False, allow_unicode=True)


@functools.cache
def _parsed(text: str):
    return yaml.load(text, Loader=LOADER)
VALUES = [NAN, INF, -INF, -1, 0, -1e-9, 1e308, 10 ** 30, 2 ** 63, True, None, "", "x",
          "1e400", "../../etc/passwd", "a" * 300, [], [1, 2], [NAN, 0, 0], {}, {"a": 1}]
NUMBERS = [NAN, INF, -INF, -1, 0, 1e308, -1e-300]  # for a numeric leaf
ALIAS_BOMB_LEVELS = (3, 5, 6)  # 10**levels leaves once expanded; 10**6 parses in milliseconds


def paths(tree, prefix=()) -> list[tuple]:
    """Every key path of a YAML tree (mappings and sequences), the root excluded."""
    out = []
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(
        tree, list) else ()
    for key, value in items:
        out.append(prefix + (key,))
        out += paths(value, prefix + (key,))
    return out


def _parent(tree, path):
    for key in path[:-1]:
        tree = tree[key]
    return tree


def _zeros(node):
    if isinstance(node, dict):
        return {k: _zeros(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_zeros(v) for v in node]
    return 0 if isinstance(node, (int, float)) and not isinstance(node, bool) else node


def _is_number(node) -> bool:
    return isinstance(node, (int, float)) and not isinstance(node, bool)


def _bomb(levels: int):
    node = [1] * 10
    for _ in range(levels - 1):
        node = [node] * 10  # the same list ten times: safe_dump writes anchors and aliases
    return node


def apply_tree_op(tree, op: str, path: tuple, value, other: tuple | None,
                  levels: int = 5) -> str:
    """Mutate ``tree`` in place; the description of what was done."""
    parent, key = _parent(tree, path), path[-1]
    where = ".".join(map(str, path))
    if op == "replace":
        parent[key] = copy.deepcopy(value)
        return f"{where} = {value!r:.60}"
    if op == "delete":
        del parent[key]
        return f"{where} deleted"
    if op == "retype":
        old = parent[key]
        parent[key] = (list(old.values()) if isinstance(old, dict) else
                       {str(i): v for i, v in enumerate(old)} if isinstance(old, list) else
                       [old])
        return f"{where}: {type(old).__name__} -> {type(parent[key]).__name__}"
    if op == "rename" and isinstance(parent, dict):
        parent[f"{key}x"] = parent.pop(key)
        return f"{where} renamed {key}x"
    if op == "share" and other is not None and other[:len(path)] != path:
        parent[key] = _parent(tree, other)[other[-1]]  # dumped as an anchor and an alias
        return f"{where} = alias of {'.'.join(map(str, other))}"
    if op == "sibling" and isinstance(parent, list) and len(parent) > 1:
        twin = (key + 1) % len(parent)  # a matrix row equal to the next: rank lost
        parent[key] = copy.deepcopy(parent[twin])
        return f"{where} = a copy of its sibling {twin}"
    if op == "zeros":
        parent[key] = _zeros(parent[key])
        return f"{where}: every number 0"
    if op == "bomb":
        parent[key] = _bomb(levels)
        return f"{where} = alias bomb of 10^{levels} leaves"
    parent[key] = copy.deepcopy(value)
    return f"{where} = {value!r:.60}"


TREE_OPS = ["numeric", "numeric", "numeric", "replace", "replace", "delete", "retype",
            "rename", "share", "sibling", "zeros", "bomb"]
BYTE_OPS = ["flip", "truncate", "insert", "utf16", "latin1", "nul", "bom", "cr", "dupkey",
            "tabs"]


@st.composite
def yaml_mutation(draw, text: str, focus: tuple[str, ...] = ()):
    """(bytes, description) of ``text`` mutated once or twice, at the tree or the byte level;
    half the tree changes are under the top-level keys ``focus`` (when given)."""
    data = copy.deepcopy(_parsed(text))
    what = []
    raw = None
    for _ in range(draw(st.integers(1, 2))):
        if raw is None and draw(st.integers(0, 2)) > 0:  # two in three at the tree level
            all_paths = paths(data)
            if focus and draw(st.booleans()):
                all_paths = [p for p in all_paths if p[0] in focus] or all_paths
            op = draw(st.sampled_from(TREE_OPS))
            if op == "numeric":  # a number of the file made NaN, inf, negative, 0, huge, tiny
                all_paths = [p for p in all_paths if _is_number(_parent(data, p)[p[-1]])] \
                    or all_paths
            path = all_paths[draw(st.integers(0, len(all_paths) - 1))]
            other = all_paths[draw(st.integers(0, len(all_paths) - 1))]
            value = draw(st.sampled_from(NUMBERS if op == "numeric" else VALUES))
            try:
                what.append(apply_tree_op(data, op, path, value, other,
                                          draw(st.sampled_from(ALIAS_BOMB_LEVELS))))
            except (KeyError, IndexError, TypeError):  # the path went with an earlier change
                continue
        else:
            if raw is None:
                raw = (dump(data) if what else text).encode()
            raw, how = byte_op(draw, raw)
            what.append(how)
    if raw is None:
        raw = dump(data).encode()
    return raw, "; ".join(what)


def byte_op(draw, raw: bytes) -> tuple[bytes, str]:
    op = draw(st.sampled_from(BYTE_OPS))
    at = draw(st.integers(0, max(len(raw) - 1, 0)))
    if op == "flip":
        bit = draw(st.integers(0, 7))
        flipped = raw[:at] + bytes([raw[at] ^ (1 << bit)]) + raw[at + 1:]
        return flipped, f"bit {bit} of byte {at} flipped"
    if op == "truncate":
        return raw[:at], f"truncated to {at} bytes"
    if op == "insert":
        junk = draw(st.binary(min_size=1, max_size=8))
        return raw[:at] + junk + raw[at:], f"{junk!r} inserted at {at}"
    if op == "utf16":
        return raw.decode("utf-8", "replace").encode("utf-16"), "re-encoded as UTF-16"
    if op == "latin1":
        text = raw.decode("utf-8", "replace") + "\n# réglé à la main\n"
        return text.encode("latin-1", "replace"), "Latin-1 comment with é appended"
    if op == "nul":
        return raw[:at] + b"\x00" + raw[at:], f"NUL inserted at {at}"
    if op == "bom":
        return b"\xef\xbb\xbf" + raw, "UTF-8 BOM prepended"
    if op == "cr":
        return raw.replace(b"\n", b"\r"), "line ends made CR"
    if op == "tabs":
        return raw.replace(b"  ", b"\t"), "indents made tabs"
    lines = raw.split(b"\n")  # dupkey: a line of some mapping repeated with another value
    keyed = [i for i, line in enumerate(lines)
             if b": " in line and not line.lstrip().startswith(b"#")]
    if not keyed:
        return raw, "no key to duplicate"
    i = keyed[draw(st.integers(0, len(keyed) - 1))]
    dup = lines[i].split(b": ")[0] + b": " + draw(st.sampled_from([b".nan", b"-1", b"[]",
                                                                   b"x"]))
    return b"\n".join(lines[:i + 1] + [dup] + lines[i + 1:]), f"line {i + 1} key duplicated"


CELLS = ["nan", "inf", "-inf", "-1", "", "1e309", "x", "999999999999", "../outside.png",
         "/etc/passwd", ".", "00000-monitor.png", "0x10", " 400"]


@st.composite
def csv_mutation(draw, text: str):
    """(bytes, description): a manifest with cells replaced, a column or row dropped or a row
    repeated, or one byte-level change."""
    if draw(st.integers(0, 3)) == 0:
        return byte_op(draw, text.encode())
    rows = list(csv.reader(io.StringIO(text)))
    op = draw(st.sampled_from(["cell", "cell", "cell", "drop_column", "drop_row", "repeat_row",
                               "extra_column"]))
    r = draw(st.integers(0, len(rows) - 1))
    c = draw(st.integers(0, len(rows[0]) - 1))
    if op == "cell":
        value = draw(st.sampled_from(CELLS))
        rows[r][c] = value
        what = f"row {r} column {rows[0][c] if r else c} = {value!r}"
    elif op == "drop_column":
        what = f"column {rows[0][c]} dropped"
        rows = [row[:c] + row[c + 1:] for row in rows]
    elif op == "drop_row":
        what = f"row {r} dropped"
        del rows[r]
    elif op == "repeat_row":
        what = f"row {r} repeated"
        rows.insert(r, list(rows[r]))
    else:
        what = f"a cell too many in row {r}"
        rows[r].append("1")
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    return out.getvalue().encode(), what


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(
        ">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def png_declaring(width: int, height: int, depth: int = 8, colour: int = 0) -> bytes:
    """A small PNG whose header declares ``width``×``height`` (valid CRCs, too little data)."""
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 64)
    return (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", idat)
            + png_chunk(b"IEND", b""))


BOMB = "a valid 20000×20000 8-bit PNG of 2 MB (400 MB decoded)"


@functools.cache
def png_bomb(side: int = 20000) -> bytes:
    """A whole, valid ``side``×``side`` 8-bit grey PNG of zeros: 2 MB that decode to 400 MB."""
    packer = zlib.compressobj(1)  # fast; zeros compress well at any level
    rows = b"\x00" * ((side + 1) * 500)  # 500 rows of a filter byte and the pixels
    idat = b"".join(packer.compress(rows) for _ in range(side // 500)) + packer.flush()
    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", idat)
            + png_chunk(b"IEND", b""))


FRAME_OPS = ["bomb", "truncate", "flip", "zero_bytes", "huge_declared", "small_declared",
             "directory", "not_png", "missing", "symlink_loop", "sixteen_bit"]


@st.composite
def frame_mutation(draw, png: bytes):
    """(op, bytes or None, description) for one frame file of a dataset."""
    op = draw(st.sampled_from(FRAME_OPS[1:]))  # the bomb (seconds to decode) is run once, as
    # an explicit example of the test
    if op == "truncate":
        at = draw(st.integers(0, len(png) - 1))
        return op, png[:at], f"PNG truncated to {at} bytes"
    if op == "flip":
        at = draw(st.integers(8, len(png) - 1))
        return op, png[:at] + bytes([png[at] ^ 0xFF]) + png[at + 1:], f"byte {at} inverted"
    if op == "bomb":  # made when the case runs (png_bomb), not when it is drawn
        return op, None, BOMB
    if op == "zero_bytes":
        return op, b"", "empty file"
    if op == "huge_declared":
        size = draw(st.sampled_from([(16000, 16000, 16, 6), (20000, 20000, 8, 0),
                                     (2 ** 31 - 1, 1, 8, 0)]))
        return op, png_declaring(*size), "PNG declaring %d×%d, %d-bit, colour type %d" % size
    if op == "small_declared":
        return op, png_declaring(8, 8), "a valid 8×8 PNG (smaller than the views)"
    if op == "sixteen_bit":
        return op, png_declaring(640, 480, 16, 2), "PNG declaring 640×480 16-bit RGB, data short"
    if op == "not_png":
        return op, b"GIF89a" + bytes(100), "a GIF's bytes under the .png name"
    return op, None, {"directory": "a directory in place of the frame",
                      "missing": "the frame file deleted",
                      "symlink_loop": "the frame a symlink to itself"}[op]
