"""The plugin API boundary: first-party plugins import the core only through ``dropwatch.api``,
and everything the API offers is real and documented."""

import ast
import re
import subprocess
import sys
from pathlib import Path

import dropwatch.api as api

PLUGINS = Path(__file__).resolve().parents[2] / "plugins"


def core_imports(path: Path):
    """(line, module) of every import of the core in one file, wherever it stands (a function's
    body too), including ``import_module("dropwatch…")`` with a literal name."""
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module == "dropwatch":
                yield node.lineno, "dropwatch." + ",".join(a.name for a in node.names)
            elif node.module.startswith("dropwatch."):
                yield node.lineno, node.module
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == "dropwatch" or alias.name.startswith("dropwatch."):
                    yield node.lineno, alias.name
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", ""))
              in ("import_module", "__import__") and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and re.match(r"dropwatch(\.|$)", node.args[0].value)):
            yield node.lineno, node.args[0].value


def test_first_party_plugins_import_the_core_only_through_the_api():
    files = sorted(PLUGINS.rglob("*.py"))
    assert len(files) > 30  # the walk really sees the plugins
    leaks = [f"{p.relative_to(PLUGINS.parent)}:{line}: {module}"
             for p in files for line, module in core_imports(p) if module != "dropwatch.api"]
    assert not leaks, "plugins reach past dropwatch.api:\n" + "\n".join(leaks)


def test_the_boundary_check_catches_a_plugin_that_reaches_past_the_api(tmp_path):
    plugin = tmp_path / "leaky.py"
    plugin.write_text("from dropwatch.api import hookimpl\n"
                      "def f():\n    from dropwatch.monitor.loop import Monitor\n"
                      "import dropwatch.storage.recorder\nfrom dropwatch import units\n"
                      "importlib.import_module('dropwatch.geometry.stereo')\n")
    assert sorted(m for _, m in core_imports(plugin)) == [
        "dropwatch.api", "dropwatch.geometry.stereo", "dropwatch.monitor.loop",
        "dropwatch.storage.recorder", "dropwatch.units"]


def test_every_name_the_api_offers_exists_and_the_readme_documents_it(repo_root):
    readme = (repo_root / "README.md").read_text()
    section = readme[readme.index("### The plugin API"):]
    section = section[:section.index("\n## ")]
    for name in api.__all__:
        assert getattr(api, name) is not None
        assert f"`{name}`" in section, f"README's plugin API section does not document {name}"
    assert sorted(api.__all__) == sorted(set(api.__all__))


def test_importing_the_api_loads_no_plugin_and_none_of_the_upper_rooms():
    # What a plugin pays for importing the API: the contracts and the helpers, not the CLI, the
    # evaluation, the offline commands or another plugin.
    code = ("import sys, dropwatch.api; print(' '.join(sorted(m for m in sys.modules if "
            "m.startswith(('dropwatch_plugins', 'dropwatch.cli', 'dropwatch.evaluation', "
            "'dropwatch.offline')))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == []
