"""numba's compiled kernels are cached outside the installed package.

A cache written into ``site-packages/dropwatch/…/__pycache__`` outlives a ``pip uninstall``, and
the folder left behind then shadows the next install as a namespace package (the README's quick
start, run in order, broke exactly so). :mod:`dropwatch.compiled_cache` points numba elsewhere.
"""

import importlib.resources
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

import dropwatch
import dropwatch_plugins


def compiled_files(folder: Path) -> dict[Path, int]:
    """numba's index (*.nbi) and data (*.nbc) files under ``folder``, with their mtimes."""
    return {p: p.stat().st_mtime_ns for pattern in ("*.nbi", "*.nbc")
            for p in folder.rglob(pattern)}


@pytest.mark.timeout(300)  # a cold cache: both kernels are compiled (~20 s on one core)
def test_run_caches_both_kernels_in_the_cache_dir_not_in_the_package(tmp_path):
    # the simulated rig with the `fast` detector, so one short run compiles both numba kernels:
    # the fast detector's window kernel (a plugin) and the one-droplet triangulation (the core)
    rig = yaml.safe_load((importlib.resources.files("dropwatch.configs") / "sim.yaml").read_text())
    rig["detector"] = {"type": "fast"}
    # The loop's size kernel would compile too, and cost the suite seconds that tell nothing new.
    rig["monitor"]["size"] = {"enabled": False}
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(rig))
    packages = [Path(dropwatch.__file__).parent, Path(dropwatch_plugins.__file__).parent]
    before = {folder: compiled_files(folder) for folder in packages}
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["DROPWATCH_CACHE_DIR"] = str(cache)

    proc = subprocess.run([sys.executable, "-m", "dropwatch", "run", "rig.yaml", "--cycles", "3"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=280)

    assert proc.returncode == 0, proc.stderr
    cached = {p.name.split(".")[0] for p in cache.rglob("*.nbi")}
    assert {"compiled_triangulation", "fast_window"} <= cached, sorted(cache.rglob("*"))
    for folder in packages:
        written = {p for p, mtime in compiled_files(folder).items()
                   if before[folder].get(p) != mtime}
        assert not written, f"numba wrote into the package: {sorted(written)}"
