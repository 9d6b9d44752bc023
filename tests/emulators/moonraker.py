"""A Moonraker peer with a small Klipper behind it, on a real HTTP socket (127.0.0.1).

The shapes follow Moonraker's docs (external_api/printer.md, introduction.md) and source
(``app.py``: ``{"result": …}`` on success; ``{"error": {"code", "message", "traceback"}}`` with
the HTTP status on failure; Klipper errors are 400, Klipper not connected is 503), and Klipper's
``gcode.py`` / ``gcode_move.py`` / ``toolhead.py``: a script runs line by line and stops at the
first error; an *unknown* command is not an error, only a ``// Unknown command:"X"`` console
line; G1 positions are G-code positions plus the offset (``toolhead.position`` includes it,
``gcode_move.gcode_position`` does not); moves outside the axis limits or before homing fail
with Klipper's messages. Every script is recorded; ``fail`` makes a command raise a given error;
``lose_answers`` runs the next scripts and then drops the connection before answering (Klipper
applied them, the client cannot know); ``stop``/``start`` take the peer down and up again on
the same port.
"""

from __future__ import annotations

import json
import re
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qsl, urlsplit


class CommandError(Exception):
    pass


class Klipper:
    """Printer state (mm) and the G-code it understands."""

    def __init__(self, homed: bool = True, axis_min=(0.0, 0.0, -5.0), axis_max=(300.0,) * 3):
        self.position = [0.0, 0.0, 0.0, 0.0]  # toolhead.position: last commanded, offset incl.
        self.homing_origin = [0.0, 0.0, 0.0, 0.0]  # SET_GCODE_OFFSET
        self.absolute = True
        self.homed = "xyz" if homed else ""
        self.axis_min, self.axis_max = list(axis_min), list(axis_max)
        self.speed_mm_s = 25.0
        self.paused = False
        self.console: list[str] = []
        self.fail: dict[str, str] = {}  # command → the error message Klipper raises for it
        self.m400_s = 0.0  # how long M400 takes (the move still running)
        self.commands = {"G0": self._g1, "G1": self._g1, "G28": self._g28, "G90": self._g90,
                         "G91": self._g91, "M400": self._m400, "M117": lambda p: None,
                         "PAUSE": self._pause, "RESUME": self._resume,
                         "SET_GCODE_OFFSET": self._set_gcode_offset}

    def run(self, script: str) -> None:
        for line in script.split("\n"):
            line = line.split(";", 1)[0].strip()
            parts = re.split(r"([A-Z_]+|[A-Z*])", line.upper())
            cmd = "".join(parts[:3]).strip()
            if not cmd:
                continue
            if cmd in self.fail:
                raise CommandError(self.fail[cmd])
            handler = self.commands.get(cmd)
            if handler is None:
                self.console.append(f'// Unknown command:"{cmd}"')
                continue
            if cmd[0] in "GM" and cmd[1:].isdigit():
                params = {parts[i]: parts[i + 1].strip() for i in range(1, len(parts), 2)}
            else:  # extended command: KEY=value words
                try:
                    params = dict(w.split("=", 1) for w in line.split()[1:])
                except ValueError:
                    raise CommandError(f"Malformed command '{line}'") from None
                params = {k.upper(): v for k, v in params.items()}
            params["#line"] = line
            handler(params)

    def status(self) -> dict:
        gcode_pos = [p - o for p, o in zip(self.position, self.homing_origin)]
        return {
            "toolhead": {"position": list(self.position), "homed_axes": self.homed,
                         "axis_minimum": self.axis_min + [0.0],
                         "axis_maximum": self.axis_max + [0.0], "status": "Ready"},
            "gcode_move": {"position": list(self.position), "gcode_position": gcode_pos,
                           "homing_origin": list(self.homing_origin),
                           "absolute_coordinates": self.absolute,
                           "speed": self.speed_mm_s * 60.0},
            "gcode": {"commands": {c: {} for c in self.commands}},
            "pause_resume": {"is_paused": self.paused},
        }

    def _g1(self, p):
        new = list(self.position)
        try:
            for i, axis in enumerate("XYZ"):
                if axis in p:
                    v = float(p[axis])
                    new[i] = v + self.homing_origin[i] if self.absolute else new[i] + v
            if "F" in p:
                if float(p["F"]) <= 0:
                    raise CommandError(f"Invalid speed in '{p['#line']}'")
                self.speed_mm_s = float(p["F"]) / 60.0
        except ValueError:
            raise CommandError(f"Unable to parse move '{p['#line']}'") from None
        ends = "%.3f %.3f %.3f [%.3f]" % tuple(new)
        if self.homed != "xyz":
            raise CommandError(f"Must home axis first: {ends}")
        if any(not lo <= v <= hi for v, lo, hi in zip(new, self.axis_min, self.axis_max)):
            raise CommandError(f"Move out of range: {ends}")
        self.position = new

    def _g28(self, p):
        self.position[:3], self.homed = [0.0, 0.0, 0.0], "xyz"

    def _g90(self, p):
        self.absolute = True

    def _g91(self, p):
        self.absolute = False

    def _m400(self, p):
        time.sleep(self.m400_s)

    def _pause(self, p):
        if self.paused:
            self.console.append("// Print already paused")
        self.paused = True

    def _resume(self, p):
        self.paused = False

    def _set_gcode_offset(self, p):
        for i, axis in enumerate("XYZ"):
            text, adjust = p.get(axis), p.get(f"{axis}_ADJUST")
            if text is None and adjust is None:
                continue
            try:
                value = float(text) if text is not None else self.homing_origin[i] + float(adjust)
            except ValueError:
                raise CommandError(f"Error on '{p['#line']}': unable to parse "
                                   f"{text if text is not None else adjust}") from None
            if int(p.get("MOVE", 0)):
                self.position[i] += value - self.homing_origin[i]
            self.homing_origin[i] = value


class MoonrakerPeer:
    """``url`` is where the plugin connects; ``scripts`` every script it sent, in order."""

    def __init__(self, klipper: Klipper | None = None, api_key: str | None = None) -> None:
        self.klipper = klipper or Klipper()
        self.api_key = api_key
        self.klippy_connected = True
        self.lose_answers = 0  # scripts run whose answer is then lost (the connection dropped)
        self.scripts: list[str] = []
        self.requests: list[tuple[str, str, dict]] = []  # method, path, headers
        self.lock = threading.Lock()
        self.port = 0
        self._server: ThreadingHTTPServer | None = None
        self.start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self) -> None:
        server = ThreadingHTTPServer(("127.0.0.1", self.port), _Handler)
        server.peer = self
        self.port = server.server_address[1]
        self._server = server
        # A short poll so that stop() (shutdown waits for the poll) takes milliseconds.
        threading.Thread(target=server.serve_forever, args=(0.02,), name="moonraker-peer",
                         daemon=True).start()

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


class _Handler(BaseHTTPRequestHandler):
    def log_message(self, *args):  # keep the test output clean
        pass

    def do_GET(self):
        self._handle()

    def do_POST(self):
        self._handle()

    def _handle(self):
        peer: MoonrakerPeer = self.server.peer
        url = urlsplit(self.path)
        length = int(self.headers.get("Content-Length") or 0)
        body = self.rfile.read(length) if length else b""
        peer.requests.append((self.command, self.path, dict(self.headers)))
        if peer.api_key and self.headers.get("X-Api-Key") != peer.api_key:
            return self._error(401, "Unauthorized")
        args = dict(parse_qsl(url.query, keep_blank_values=True))
        if body and self.headers.get("Content-Type", "").startswith("application/json"):
            args.update(json.loads(body))
        if url.path not in ("/printer/gcode/script", "/printer/objects/query"):
            return self._error(404, "Not Found")
        if not peer.klippy_connected:
            return self._error(503, "Klippy Host not connected")
        if url.path == "/printer/objects/query":
            return self._query(peer, args)
        if "script" not in args:
            return self._error(400, "No data for argument: script")
        with peer.lock:  # Klipper runs one script at a time (the gcode mutex)
            peer.scripts.append(args["script"])
            try:
                peer.klipper.run(args["script"])
            except CommandError as exc:
                return self._error(400, str(exc))
            if peer.lose_answers:
                peer.lose_answers -= 1
                self.close_connection = True  # no answer at all: the client sees a reset
                return
        self._reply(200, {"result": "ok"})

    def _query(self, peer: MoonrakerPeer, args: dict):
        objects = args.get("objects")
        if objects is None:  # query-string form: obj=attr,attr (blank: every attribute)
            objects = {k: (v.split(",") if v else None) for k, v in args.items()}
        with peer.lock:
            full = peer.klipper.status()
        status = {}
        for name, attrs in objects.items():
            if name in full:  # unknown objects and attributes are left out, not errors
                status[name] = {a: v for a, v in full[name].items() if attrs is None or a in attrs}
        self._reply(200, {"result": {"eventtime": time.monotonic(), "status": status}})

    def _error(self, code: int, message: str):
        self._reply(code, {"error": {"code": code, "message": message,
                                     "traceback": f"tornado.web.HTTPError: HTTP {code}"}})

    def _reply(self, code: int, doc: dict):
        data = json.dumps(doc).encode()
        try:
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except ConnectionError:  # the client gave up waiting (a timed-out M400): as Tornado does
            pass
