"""OctoPrint's virtual printer on a pty: a G-code firmware simulator the project did not write.

``octoprint.plugins.virtual_printer.virtual.VirtualPrinter`` (OctoPrint 1.11.8, PyPI) is the
Marlin-like printer OctoPrint's own developers test against: line numbers and checksums checked,
``Resend:`` requests (and four simulated communication errors at fixed line numbers), G90/G91,
G0/G1 through a small planner queue, M400, M114, G92, M110, M117, M25, and M206/M503 on a
virtual EEPROM. It stands in for a serial port (``write``/``readline``); here it sits behind the
master side of a real pty, so :class:`GcodeLink` opens the slave path as it opens
``/dev/ttyACM0``.

OctoPrint itself is not a dependency: its pins (Flask, Tornado, Click, psutil, …) have no place
in dropwatch's environment. :func:`install` puts the wheel and the twelve small libraries its
virtual printer needs at import time into a folder of their own (``pip install --no-deps
--target``, pinned), once per machine, and the printer runs in a child process with that folder
on its path, so nothing of OctoPrint is imported by the test process. Its configuration comes
from OctoPrint's own settings classes (``octoprint.settings``, ``plugin_settings``) in a scratch
base folder, with the plugin's shipped defaults (``VirtualPrinterPlugin.get_settings_defaults``);
a test may override some of them (e.g. ``simulated_errors``), nothing else is stubbed.

The child takes one JSON object a line on stdin and answers each with one on stdout: ``open``
(a new printer on a new pty, settings overrides given), ``state`` (what the printer holds),
``debug`` (one of its ``!!DEBUG:`` commands, written straight into it, as from its terminal),
``corrupt_next`` (flip a bit of the host's next line on the way in: line noise) and ``quit``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

VERSION = "1.11.8"
# OctoPrint without its dependencies, and what its virtual printer's imports reach (octoprint.util
# and octoprint.settings pull in netaddr, netifaces, requests, werkzeug, jinja2, webassets, …),
# pinned inside OctoPrint's own ranges. PyYAML, pydantic 2, pyserial and packaging come from
# dropwatch's environment.
REQUIREMENTS = (
    f"octoprint=={VERSION}", "frozendict==2.4.6", "netaddr==1.3.0", "netifaces==0.11.0",
    "requests==2.32.3", "urllib3==2.2.3", "idna==3.10", "certifi==2024.8.30",
    "werkzeug==3.0.6", "markupsafe==3.0.2", "jinja2==3.1.4", "webassets==2.0",
    "more-itertools==10.5.0",
)
INSTALL_TIMEOUT_S = 100.0  # under pytest-timeout's 120 s, so a slow index is a clean skip


def cache_root(environ=os.environ) -> Path:
    """``DROPWATCH_TEST_CACHE``, else ``$XDG_CACHE_HOME/dropwatch-tests``, else
    ``~/.cache/dropwatch-tests``."""
    if environ.get("DROPWATCH_TEST_CACHE"):
        return Path(environ["DROPWATCH_TEST_CACHE"])
    xdg = environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "dropwatch-tests"


def install(root: Path | None = None) -> Path:
    """The folder holding OctoPrint's virtual printer and its import-time libraries, installed
    there first if need be. Raises RuntimeError with pip's last words when it cannot be."""
    root = cache_root() if root is None else root
    key = hashlib.sha256(" ".join(REQUIREMENTS).encode()).hexdigest()[:10]
    target = root / f"octoprint-{VERSION}-{key}"
    if (target / ".complete").exists():
        return target
    root.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".installing-", dir=root))
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check",
           "--no-deps", "--no-input", "--target", str(scratch), *REQUIREMENTS]
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=INSTALL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        shutil.rmtree(scratch, ignore_errors=True)
        raise RuntimeError(f"pip did not finish within {INSTALL_TIMEOUT_S:.0f} s") from None
    if done.returncode != 0:
        shutil.rmtree(scratch, ignore_errors=True)
        said = [ln for ln in done.stderr.splitlines() if ln.strip()
                and not ln.startswith("WARNING: Location")]
        raise RuntimeError(f"pip install {' '.join(REQUIREMENTS)} failed: "
                           f"{said[-1] if said else done.returncode}")
    (scratch / ".complete").write_text(" ".join(REQUIREMENTS) + "\n")
    try:
        scratch.rename(target)  # atomic: another session's finished copy is as good
    except OSError:
        shutil.rmtree(scratch, ignore_errors=True)
    return target


class VirtualPrinterProcess:
    """The child process; :meth:`open` gives a new printer on a new pty each time."""

    def __init__(self, target: Path, scratch: Path) -> None:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [str(target), *filter(None, [os.environ.get("PYTHONPATH")])]))
        env["PYTHONWARNINGS"] = "ignore"  # requests warns it has no charset detector: not used
        self._proc = subprocess.Popen([sys.executable, __file__, str(scratch)], env=env,
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                      bufsize=1)
        self._lock = threading.Lock()
        hello = self._read()
        self.version = hello["octoprint"]

    def open(self, link: Path, **settings) -> str:
        """A new virtual printer (the previous one closed) with the plugin's defaults, updated
        by ``settings``; its pty's slave path is linked at ``link``, which is returned."""
        return self.call("open", link=str(link), settings=settings)["port"]

    def state(self) -> dict:
        return self.call("state")

    def debug(self, command: str) -> None:
        self.call("debug", text=command)

    def corrupt_next(self) -> None:
        self.call("corrupt_next")

    def call(self, op: str, **args) -> dict:
        with self._lock:
            self._proc.stdin.write(json.dumps({"op": op, **args}) + "\n")
            self._proc.stdin.flush()
            answer = self._read()
        if "error" in answer:
            raise RuntimeError(f"virtual printer: {answer['error']}")
        return answer

    def close(self) -> None:
        if self._proc.poll() is None:
            try:
                self.call("quit")
            except (OSError, RuntimeError, ValueError):
                pass
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def _read(self) -> dict:
        line = self._proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the virtual printer's process ended (exit {self._proc.poll()})")
        return json.loads(line)


# -- the child: runs with OctoPrint on its path ----------------------------------------------

def _serve(scratch: str) -> None:
    import select
    import tty

    # The answers get a stdout of their own; anything OctoPrint prints goes to stderr.
    answers = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr

    import octoprint
    import octoprint.plugin as oplugin
    import octoprint.settings as osettings
    from octoprint.plugins.virtual_printer import VirtualPrinterPlugin
    from octoprint.plugins.virtual_printer.virtual import VirtualPrinter

    # OctoPrint's real settings and (empty) plugin manager, in a scratch base folder: the
    # printer reads its configuration through them and asks the manager for action hooks.
    osettings.settings(init=True, basedir=scratch)
    oplugin.plugin_manager(init=True, plugin_folders=[], plugin_entry_points=[])
    defaults = VirtualPrinterPlugin().get_settings_defaults()
    current: dict = {}

    def reply(obj: dict) -> None:
        answers.write(json.dumps(obj) + "\n")
        answers.flush()

    def close_current() -> None:
        if current:
            current["stop"].set()
            current["printer"].close()
            for fd in (current["master"], current["slave"]):
                os.close(fd)
            current.clear()

    def host_to_printer(printer, master, stop, state) -> None:
        pending = b""
        while not stop.is_set():
            try:
                ready, _, _ = select.select([master], [], [], 0.05)
                if not ready:
                    continue
                pending += os.read(master, 4096)
            except OSError:
                return
            while b"\n" in pending:  # a line at a time, as OctoPrint's own host writes them
                line, pending = pending.split(b"\n", 1)
                if state["corrupt"]:
                    state["corrupt"] -= 1
                    i = len(line) // 2
                    line = line[:i] + bytes([line[i] ^ 0x02]) + line[i + 1:]
                state["received"].append(line.decode("ascii", "replace"))
                data = line + b"\n"
                while data and not stop.is_set():  # write() takes what its RX buffer holds
                    try:
                        data = data[printer.write(data) or 0:]
                    except Exception:  # SerialTimeoutException: its buffer stayed full
                        continue

    def printer_to_host(printer, master, stop) -> None:
        while not stop.is_set():
            try:
                line = printer.readline()  # b"" after its read timeout
            except Exception:  # closed under us
                return
            if line and not stop.is_set():
                try:
                    os.write(master, line if line.endswith(b"\n") else line + b"\n")
                except OSError:
                    return

    reply({"octoprint": octoprint.__version__})
    for raw in sys.stdin:
        request = json.loads(raw)
        op = request["op"]
        try:
            if op == "open":
                close_current()
                folder = tempfile.mkdtemp(prefix="vp-", dir=scratch)
                config = oplugin.plugin_settings("virtual_printer",
                                                 defaults={**defaults, **request["settings"]})
                printer = VirtualPrinter(config, None, folder, read_timeout=0.2)
                master, slave = os.openpty()
                tty.setraw(slave)  # no echo, no line discipline: bytes pass as on a UART
                link = request["link"]
                tmp = f"{link}.new"
                if os.path.lexists(tmp):
                    os.unlink(tmp)
                os.symlink(os.ttyname(slave), tmp)
                os.replace(tmp, link)
                stop = threading.Event()
                state = {"corrupt": 0, "received": []}
                current.update(printer=printer, master=master, slave=slave, stop=stop,
                               state=state)
                for target in (lambda: host_to_printer(printer, master, stop, state),
                               lambda: printer_to_host(printer, master, stop)):
                    threading.Thread(target=target, daemon=True).start()
                reply({"port": link})
            elif op == "state":
                p = current["printer"]
                # the printer's own bookkeeping (private attributes: it has no public view)
                eeprom = p._virtual_eeprom.eeprom if p._virtual_eeprom else {}
                reply({"x": p._lastX, "y": p._lastY, "z": p._lastZ, "relative": p._relative,
                       "last_n": p.lastN, "home_offset": eeprom.get("home_offset", {}).get(
                           "params"), "received": current["state"]["received"]})
            elif op == "debug":
                current["printer"].write(f"!!DEBUG:{request['text']}\n".encode("ascii"))
                reply({})
            elif op == "corrupt_next":
                current["state"]["corrupt"] += 1
                reply({})
            elif op == "quit":
                close_current()
                reply({})
                break
            else:
                reply({"error": f"unknown op {op!r}"})
        except Exception as exc:  # told to the parent, which raises it
            reply({"error": f"{op}: {type(exc).__name__}: {exc}"})
    answers.flush()
    os._exit(0)  # the printer's worker threads are not daemons: do not wait for them


if __name__ == "__main__":
    _serve(sys.argv[1])
