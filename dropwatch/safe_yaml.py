"""The one YAML reader for every file dropwatch is handed (config, calibration, dataset spec):
UTF-8 only (a byte-order mark is fine), and bounded, so no file can exhaust memory or CPU.

The bounds are counted while the document is composed, before anything is built from it: the
file's size, the aliases it uses, the nodes it holds once every alias is expanded (an alias
bomb's few lines stand for 10⁹ nodes), and how deeply it nests. They are far above what a real
file needs: the largest config in ``configs/`` is 2.2 kB (~150 nodes, 5 levels deep); a saved
27-point calibration is 8 kB (~500 nodes, 6 levels), ~250 bytes and ~17 nodes per point.
"""

from __future__ import annotations

from pathlib import Path

import yaml
from yaml.events import AliasEvent

MAX_BYTES = 1 << 20  # 1 MiB: a calibration of ~4000 points; parsed in seconds at worst
MAX_NODES = 100_000  # after expanding aliases: ~6000 calibration points
MAX_ALIASES = 1_000
MAX_DEPTH = 64
LIMITS = (f"limits: {MAX_BYTES // (1 << 20)} MiB, {MAX_NODES:,} values with aliases expanded, "
          f"{MAX_ALIASES:,} aliases, {MAX_DEPTH} levels of nesting")

_BOM = b"\xef\xbb\xbf"


class YamlFileError(Exception):
    """A file that is not bounded UTF-8 YAML; the message is one line, without the file name."""


class _Refused(yaml.YAMLError):
    def __init__(self, problem: str, mark) -> None:
        super().__init__(problem)
        self.problem, self.problem_mark = problem, mark


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader that counts, while composing, the nodes (aliases expanded), aliases and depth."""

    def __init__(self, text: str) -> None:
        super().__init__(text)
        self._nodes = self._aliases = self._depth = 0
        self._sizes: dict[int, int] = {}  # id(node) -> its node count with aliases expanded

    def _add(self, count: int, mark) -> None:
        self._nodes += count
        if self._nodes > MAX_NODES:
            raise _Refused(f"more than {MAX_NODES:,} values with aliases expanded (an alias "
                           f"bomb?); {LIMITS}", mark)

    def fetch_flow_collection_start(self, TokenClass):
        # The scanner looks ahead over every open `[`/`{` (possible simple keys): refuse deep
        # flow nesting here, before that lookahead costs seconds, not only when composing.
        if self.flow_level >= MAX_DEPTH:
            raise _Refused(f"nested deeper than {MAX_DEPTH} levels; {LIMITS}", self.get_mark())
        super().fetch_flow_collection_start(TokenClass)

    def compose_node(self, parent, index):
        if self.check_event(AliasEvent):
            event = self.peek_event()
            self._aliases += 1
            if self._aliases > MAX_ALIASES:
                raise _Refused(f"more than {MAX_ALIASES:,} aliases; {LIMITS}", event.start_mark)
            anchored = self.anchors.get(event.anchor)
            if anchored is not None:
                if id(anchored) not in self._sizes:
                    raise _Refused(f"alias *{event.anchor} refers to a node that contains it "
                                   "(a recursive structure)", event.start_mark)
                self._add(self._sizes[id(anchored)], event.start_mark)
            return super().compose_node(parent, index)
        mark = self.peek_event().start_mark
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise _Refused(f"nested deeper than {MAX_DEPTH} levels; {LIMITS}", mark)
        self._add(1, mark)
        before = self._nodes
        node = super().compose_node(parent, index)
        self._sizes[id(node)] = self._nodes - before + 1
        self._depth -= 1
        return node


def decode_utf8(data: bytes) -> str:
    """``data`` as text; :class:`YamlFileError` naming the first byte that is not UTF-8."""
    skip = len(_BOM) if data.startswith(_BOM) else 0
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise YamlFileError("is UTF-16 text (it starts with a UTF-16 byte-order mark); save it "
                            "as UTF-8")
    nul = data.find(b"\x00")
    if nul >= 0:  # valid UTF-8, but never in a text file: UTF-16 without a byte-order mark
        raise YamlFileError(f"is not UTF-8 text: byte {nul} is a NUL (UTF-16?); save it as UTF-8")
    try:
        return data[skip:].decode("utf-8")
    except UnicodeDecodeError as exc:
        at = skip + exc.start
        raise YamlFileError(f"is not UTF-8 text: byte {at} (0x{data[at]:02x}) cannot be decoded; "
                            "save it as UTF-8") from None


def read_text(path: Path) -> str:
    """The UTF-8 text of ``path``, refused unread past :data:`MAX_BYTES` (OSError passes)."""
    with open(path, "rb") as fh:
        data = fh.read(MAX_BYTES + 1)
    check_size(data)
    return decode_utf8(data)


def check_size(data: bytes) -> None:
    if len(data) > MAX_BYTES:
        raise YamlFileError(f"is larger than {MAX_BYTES:,} bytes, more than any config, "
                            f"calibration or dataset file needs; {LIMITS}")


def parse(text: str):
    """The YAML document in ``text``, built with the safe constructors under the limits above.

    Raises :class:`YamlFileError` with one line naming the line (or byte) of the problem."""
    check_size(text.encode("utf-8", "surrogatepass"))
    loader = None
    try:
        loader = _BoundedLoader(text)
        return loader.get_single_data()
    except yaml.reader.ReaderError as exc:  # a control character PyYAML does not accept
        at = len(text[:exc.position].encode("utf-8", "surrogatepass"))
        raise YamlFileError(f"byte {at}: character U+{exc.character:04X} is not allowed in YAML"
                            ) from None
    except _Refused as exc:
        raise YamlFileError(f"line {exc.problem_mark.line + 1}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1} " if mark else ""
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise YamlFileError(f"{where}is not valid YAML: {problem}") from None
    except (ValueError, OverflowError) as exc:  # a value the constructors cannot build
        raise YamlFileError(f"is not valid YAML: a value cannot be read: {exc}") from None
    finally:
        if loader is not None:
            loader.dispose()
