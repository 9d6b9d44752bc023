"""The plugin host: default plugins by name, entry points, clashes, hooks without a spec,
blocking."""

import importlib.metadata
import sys

import pytest

from dropwatch.api import Registration, hookimpl
from dropwatch.plugin_host import DEFAULT_PLUGINS, PluginError, build_registry, make_plugin_manager

from helpers import Toy, ToyPlugin, ToySettings


def test_first_party_plugins_are_registered_by_name():
    pm = make_plugin_manager()
    registry = build_registry(pm)
    assert {"sim", "replay"} <= set(registry.names("camera"))
    assert {"paper", "hough"} <= set(registry.names("detector"))
    assert "log" in registry.names("alarm")
    assert pm.get_plugin("sim") is not None  # registered under its name in DEFAULT_PLUGINS
    assert {n for n, _ in pm.list_name_plugin()} >= set(DEFAULT_PLUGINS)
    assert registry.entries("camera")[0].plugin_name in DEFAULT_PLUGINS


def test_first_party_plugins_need_no_installed_metadata(monkeypatch):
    # A checkout whose package metadata is missing or stale: no entry point at all.
    monkeypatch.setattr(importlib.metadata, "entry_points", lambda **kw: [])
    pm = make_plugin_manager()
    assert all(pm.get_plugin(name) is not None for name in DEFAULT_PLUGINS)
    assert "integral" in build_registry(pm).names("policy")


def third_party_package(folder, name="thirdparty_plugin", entry_point="third_party"):
    """A third party's installed package on ``folder``: a module and its dist-info with an entry
    point in the ``dropwatch`` group, as pip would leave them."""
    (folder / f"{name}.py").write_text(
        "from dropwatch.api import Registration, Settings, hookimpl\n"
        "class S(Settings):\n    pass\n"
        "@hookimpl\ndef dropwatch_alarms():\n"
        "    yield Registration('pager', object, S, 'pages the night shift')\n")
    info = folder / f"{name}-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[dropwatch]\n{entry_point} = {name}\n")


def test_a_third_party_plugin_comes_through_the_entry_point_group(tmp_path, monkeypatch):
    third_party_package(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    pm = make_plugin_manager()
    registry = build_registry(pm)
    assert pm.get_plugin("third_party") is not None
    assert [e.plugin_name for e in registry.entries("alarm") if e.registration.name == "pager"] \
        == ["third_party"]
    blocked = build_registry(make_plugin_manager(block=["third_party"]))
    assert "pager" not in blocked.names("alarm") and "log" in blocked.names("alarm")
    sys.modules.pop("thirdparty_plugin", None)


def test_a_plugin_added_for_one_test():
    registry = build_registry(make_plugin_manager([ToyPlugin()], installed=False))
    assert registry.names("stage") == ["toy"]
    assert registry.get("stage", "toy").settings is ToySettings


def test_two_plugins_claiming_one_type_is_an_error_naming_both():
    class Clash:
        @hookimpl
        def dropwatch_stages(self):
            yield Registration("toy", Toy, ToySettings, "another toy")

    toy, clash = ToyPlugin(), Clash()
    pm = make_plugin_manager([toy, clash], installed=False)
    with pytest.raises(PluginError, match="stage type 'toy' is registered by both plugin") as err:
        build_registry(pm)
    assert repr(pm.get_name(toy)) in str(err.value) and repr(pm.get_name(clash)) in str(err.value)


def test_hook_without_spec_is_rejected():
    class Typo:
        @hookimpl
        def dropwatch_stagess(self):
            return []

    with pytest.raises(PluginError, match="dropwatch_stagess"):
        make_plugin_manager([Typo()], installed=False)


def test_a_hook_yielding_the_wrong_thing_is_an_error():
    class Wrong:
        @hookimpl
        def dropwatch_cameras(self):
            yield ("toy", Toy)

    with pytest.raises(PluginError, match="not a dropwatch.api.Registration"):
        build_registry(make_plugin_manager([Wrong()], installed=False))


def test_a_registration_hook_answering_none_is_an_error_not_a_misattribution():
    class Silent:
        @hookimpl
        def dropwatch_stages(self):
            return None

    with pytest.raises(PluginError, match="dropwatch_stages returned None"):
        build_registry(make_plugin_manager([ToyPlugin(), Silent()], installed=False))


def test_blocked_plugins_are_not_loaded(monkeypatch):
    registry = build_registry(make_plugin_manager(block=["hough_detector"]))
    assert "hough" not in registry.names("detector")
    monkeypatch.setenv("DROPWATCH_BLOCK_PLUGINS", "hough_detector, log_alarm")
    registry = build_registry(make_plugin_manager())
    assert "hough" not in registry.names("detector") and "log" not in registry.names("alarm")


def test_blocking_a_plugin_the_config_needs_is_one_line_naming_both(monkeypatch, capsys):
    from dropwatch.cli.main import main

    monkeypatch.setenv("DROPWATCH_BLOCK_PLUGINS", "paper_detector")
    assert main(["run", "--cycles", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "detector.type: 'paper' is provided by plugin 'paper_detector', which is blocked" in err
    assert "DROPWATCH_BLOCK_PLUGINS" in err
