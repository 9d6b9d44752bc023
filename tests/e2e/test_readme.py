"""The README is the user's contract: its quick start (which CI runs), its config reference."""

import re
import subprocess

from dropwatch import config as cfg


def quick_start(readme: str) -> list[str]:
    block = re.search(r"^```(?:sh|bash|shell|console)?\n(.*?)^```", readme, re.S | re.M).group(1)
    return [line.removeprefix("$ ") for line in block.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def test_quick_start_is_two_commands_and_ci_runs_both_in_order(repo_root):
    commands = quick_start((repo_root / "README.md").read_text())
    assert len(commands) == 2
    assert "dropwatch run" in commands[0] and "pytest" in commands[1]
    # .ci/run extracts the quick start itself; --dry-run prints what it would run
    ci = subprocess.run(["bash", str(repo_root / ".ci" / "run"), "--dry-run"], capture_output=True,
                        text=True, timeout=60, stdin=subprocess.DEVNULL)
    assert ci.returncode == 0, ci.stderr
    lines = ci.stdout.splitlines()
    # between the two: PyGObject from the aravis extra, for the aravis camera's tests
    assert lines[1].startswith("+ (the aravis extra) python -m pip install") \
        and "PyGObject>=3.50,<3.51" in lines[1]
    assert lines[:1] + lines[2:] == [f"+ {c}" for c in commands] + [
        "+ (outside the checkout) dropwatch --version",
        "+ (outside the checkout) dropwatch run --cycles 5"]


def test_every_core_option_is_documented_in_the_readme(repo_root):
    readme = (repo_root / "README.md").read_text()
    sections = {"rig": cfg.RigSection, "scene": cfg.SceneSection,
                "calibration": cfg.CalibrationSection, "monitor": cfg.MonitorSection,
                "record": cfg.RecordSection, "tolerance": cfg.ToleranceSection,
                "delivery": cfg.DeliverySection}
    missing = [f"{s}.{f}" for s, model in sections.items()
               for f, field in model.model_fields.items()
               if field.annotation not in sections.values()  # a subsection: its own fields count
               and f"`{f}`" not in readme and f"`tolerance.{f}`" not in readme]
    assert not missing, f"undocumented options: {missing}"


def test_every_plugin_page_is_in_the_readme(repo_root):
    readme = (repo_root / "README.md").read_text()
    pages = sorted((repo_root / "docs" / "plugins").glob("*.md"))
    assert pages and all(f"docs/plugins/{p.name}" in readme for p in pages)
    for link in ("deploy/strobe/strobe.ino", "deploy/strobe/WIRING.md", "deploy/strobe/PROTOCOL.md"):
        assert (repo_root / link).exists() and link in readme
