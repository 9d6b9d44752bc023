import pytest

from dropwatch.plugin_host import build_registry, make_plugin_manager


@pytest.fixture(scope="session")
def registry():
    """The installed plugins, found through the `dropwatch` entry-point group as in production."""
    return build_registry(make_plugin_manager())
