"""Every library the core and the first-party plugins import is declared in pyproject.toml."""

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OURS = {"dropwatch", "dropwatch_plugins"}


def imported_top_levels(folder: Path) -> dict[str, str]:
    """Top-level module -> one place that imports it, for every absolute import under folder."""
    seen: dict[str, str] = {}
    for path in sorted(folder.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                seen.setdefault(name.split(".")[0], f"{path.relative_to(ROOT)}:{node.lineno}")
    return seen


# Import name -> distribution, for optional libraries that may not be installed here (so
# packages_distributions() cannot tell); an installed one is looked up as usual.
IMPORT_NAMES = {"gi": "pygobject"}
EXTRAS_FOR_PLUGINS = {"aravis"}  # extras a first-party plugin's optional import may come from


def _names(deps) -> set[str]:
    return {re.split(r"[<>=!~\[; ]", d, maxsplit=1)[0].lower().replace("_", "-") for d in deps}


def declared() -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return _names(project["dependencies"])


def declared_optional() -> set[str]:
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"].get(
        "optional-dependencies", {})
    return set().union(*(_names(extras.get(e, [])) for e in EXTRAS_FOR_PLUGINS))


def test_every_imported_library_is_a_declared_dependency():
    owners = importlib.metadata.packages_distributions()
    missing = []
    for folder in ("dropwatch", "plugins"):
        # the core needs its dependencies; a plugin may import a library of a plugin extra
        wanted = declared() | (declared_optional() if folder == "plugins" else set())
        for module, where in imported_top_levels(ROOT / folder).items():
            if module in OURS or module in sys.stdlib_module_names:
                continue
            dists = {d.lower().replace("_", "-")
                     for d in owners.get(module, [IMPORT_NAMES.get(module, module)])}
            if not dists & wanted:
                missing.append(f"{module} ({', '.join(sorted(dists))}), imported at {where}")
    assert not missing, "imported but not declared in pyproject.toml:\n" + "\n".join(missing)


def test_the_aravis_plugins_gi_comes_from_its_extra_not_the_core_dependencies():
    assert "gi" in imported_top_levels(ROOT / "plugins")
    assert "pygobject" in declared_optional() and "pygobject" not in declared()
    assert "gi" not in imported_top_levels(ROOT / "dropwatch")


def test_the_check_knows_a_library_from_the_standard_library():
    found = imported_top_levels(ROOT / "dropwatch")
    assert {"numpy", "scipy", "json"} <= set(found)
    assert "scipy" in declared() and "json" in sys.stdlib_module_names
