"""dropwatch.compiled_cache: numba's cache goes to a writable folder outside the package."""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

import dropwatch
import dropwatch_plugins
from dropwatch import compiled_cache

PACKAGES = [Path(m.__file__).parent.resolve() for m in (dropwatch, dropwatch_plugins)]


@pytest.fixture
def unusable(tmp_path) -> Path:
    """A path no one can make a folder at, root included: its parent is a file."""
    (tmp_path / "a-file").write_text("")
    return tmp_path / "a-file" / "cache"


@pytest.fixture
def own_temp(tmp_path, monkeypatch) -> Path:
    """The temporary directory, redirected into the test's folder."""
    temp = tmp_path / "temp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    return temp


def writable_outside_the_package(folder: Path) -> bool:
    probe = folder / "probe"
    probe.write_text("")
    probe.unlink()
    return not any(folder.resolve().is_relative_to(p) for p in PACKAGES)


def test_the_first_usable_folder_wins(tmp_path):
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "numba"), "DROPWATCH_CACHE_DIR": str(tmp_path / "dw"),
           "CACHE_DIRECTORY": f"{tmp_path / 'systemd'}:{tmp_path / 'other'}",
           "XDG_CACHE_HOME": str(tmp_path / "xdg"), "HOME": str(tmp_path / "home")}
    order = ["NUMBA_CACHE_DIR", "DROPWATCH_CACHE_DIR", "CACHE_DIRECTORY", "XDG_CACHE_HOME"]
    expected = [tmp_path / "numba", tmp_path / "dw", tmp_path / "systemd",
                tmp_path / "xdg" / "dropwatch", tmp_path / "home" / ".cache" / "dropwatch"]
    for i, folder in enumerate(expected):
        assert compiled_cache.choose(env) == folder
        assert folder.is_dir()
        if i < len(order):
            env.pop(order[i])


def test_a_folder_that_cannot_be_written_falls_back(unusable, tmp_path):
    env = {"DROPWATCH_CACHE_DIR": str(unusable), "HOME": str(tmp_path / "home")}
    assert compiled_cache.choose(env) == tmp_path / "home" / ".cache" / "dropwatch"
    env["XDG_CACHE_HOME"] = "relative/cache"  # ignored, as the XDG spec says
    assert compiled_cache.choose(env) == tmp_path / "home" / ".cache" / "dropwatch"


def test_with_nowhere_writable_it_takes_a_folder_of_its_own_in_temp(unusable, own_temp):
    env = {"NUMBA_CACHE_DIR": str(unusable), "DROPWATCH_CACHE_DIR": str(unusable),
           "CACHE_DIRECTORY": str(unusable), "XDG_CACHE_HOME": str(unusable), "HOME": str(unusable)}
    folder = compiled_cache.choose(env)
    assert folder.parent == own_temp and writable_outside_the_package(folder)
    assert compiled_cache.choose(env) == folder  # the same one next time: the cache is reused
    assert folder.stat().st_mode & 0o777 == 0o700


def test_a_temp_folder_others_can_write_to_is_not_used(unusable, own_temp):
    shared = own_temp / f"dropwatch-{os.getuid()}-cache"
    shared.mkdir()
    shared.chmod(0o777)  # someone else's, or anyone's: its pickles could be anyone's
    folder = compiled_cache.choose({"HOME": str(unusable)})
    assert folder != shared and folder.parent == own_temp and writable_outside_the_package(folder)


def test_configure_sets_numba_s_variable_and_its_config_if_numba_is_imported(tmp_path, monkeypatch):
    import numba.core.config

    monkeypatch.setattr(numba.core.config, "CACHE_DIR", "")
    env = {"DROPWATCH_CACHE_DIR": str(tmp_path / "dw")}
    assert compiled_cache.configure(env) == tmp_path / "dw"
    assert env["NUMBA_CACHE_DIR"] == str(tmp_path / "dw") == numba.core.config.CACHE_DIR


def test_importing_dropwatch_sets_the_variable_and_does_not_import_numba(unusable, tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(DROPWATCH_CACHE_DIR=str(unusable), XDG_CACHE_HOME=str(tmp_path / "xdg"))
    code = "import os, sys, dropwatch; print('numba' in sys.modules, os.environ['NUMBA_CACHE_DIR'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["False", str(tmp_path / "xdg" / "dropwatch")]
