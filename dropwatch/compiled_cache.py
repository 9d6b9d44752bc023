"""Where numba caches dropwatch's compiled kernels: a per-user cache folder, never the package.

numba's ``cache=True`` writes next to the sources by default, into ``__pycache__`` inside the
installed package. ``pip`` does not remove what it did not install, so after an uninstall (or
``pip install -e`` over a ``pip install .``) that folder stays behind as a namespace package
``dropwatch`` that shadows the next install. :func:`configure` therefore points numba at a folder
of its own before any kernel is decorated (numba picks a function's cache place when it is
decorated); ``dropwatch/__init__.py`` calls it first thing, so the plugins' kernels, which import
the core's API, are covered too.

The folder is the first of these that exists or can be made, and is writable:

1. ``NUMBA_CACHE_DIR``, if the user set it (numba's own setting);
2. ``DROPWATCH_CACHE_DIR``;
3. ``CACHE_DIRECTORY``, which systemd sets for a service with ``CacheDirectory=`` (a service
   whose home is read-only has no other place);
4. ``$XDG_CACHE_HOME/dropwatch``, or ``~/.cache/dropwatch``;
5. a folder of this user's in the temporary directory.

numba checks the folder too, and if it cannot write there silently goes back to ``__pycache__``,
which is why each candidate is tried here first. numba keys its cache by source file and numba
version, so several installs can share one folder.
"""

from __future__ import annotations

import os
import stat
import sys
import tempfile
from collections.abc import Mapping, MutableMapping
from pathlib import Path

ENV = "DROPWATCH_CACHE_DIR"
NUMBA_ENV = "NUMBA_CACHE_DIR"


def _writable(folder: Path) -> bool:
    """Whether ``folder`` exists (made if need be) and a file can be written in it, as numba
    checks it."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError:
        return False
    return True


def _private_temp_folder() -> Path:
    """This user's folder in the temporary directory: ``dropwatch-<uid>-cache``, if it is this
    user's alone (numba's cache files are pickles, so a folder another user can write to is not
    loaded from), else a new one of its own."""
    uid = os.getuid() if hasattr(os, "getuid") else None
    folder = Path(tempfile.gettempdir()) / f"dropwatch-{uid if uid is not None else 'user'}-cache"
    try:
        folder.mkdir(mode=0o700, exist_ok=True)
        st = folder.lstat()
        if (stat.S_ISDIR(st.st_mode) and (uid is None or st.st_uid == uid)
                and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) and _writable(folder)):
            return folder
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix="dropwatch-cache-"))


def _candidates(environ: Mapping[str, str]) -> list[Path]:
    """The folders to try, in order (see the module's docstring)."""
    found = [environ.get(NUMBA_ENV, ""), environ.get(ENV, ""),
             environ.get("CACHE_DIRECTORY", "").split(":")[0]]  # systemd: a ':'-separated list
    xdg = environ.get("XDG_CACHE_HOME", "")
    if os.path.isabs(xdg):  # the XDG spec: a relative path is to be ignored
        found.append(os.path.join(xdg, "dropwatch"))
    home = environ.get("HOME") or os.path.expanduser("~")
    if os.path.isabs(home):
        found.append(os.path.join(home, ".cache", "dropwatch"))
    return [Path(os.path.abspath(os.path.expanduser(p))) for p in found if p]


def choose(environ: Mapping[str, str] = os.environ) -> Path:
    """The folder numba's cache goes in: the first usable of the module's list."""
    for folder in _candidates(environ):
        if _writable(folder):
            return folder
    return _private_temp_folder()


def configure(environ: MutableMapping[str, str] = os.environ) -> Path:
    """Point numba's cache at :func:`choose`'s folder, and return it.

    If numba is not imported yet, only ``NUMBA_CACHE_DIR`` is set (numba reads it when imported;
    importing it here would slow down every start); if it is, ``numba.config.CACHE_DIR`` is set
    as well. Worker processes inherit the variable. Call it before any ``cache=True`` function is
    decorated: those decorated earlier keep the place numba picked for them.
    """
    folder = choose(environ)
    if environ.get(NUMBA_ENV) != str(folder):
        environ[NUMBA_ENV] = str(folder)
    numba_config = sys.modules.get("numba.core.config")
    if numba_config is not None and getattr(numba_config, "CACHE_DIR", None) != str(folder):
        numba_config.CACHE_DIR = str(folder)
    return folder
