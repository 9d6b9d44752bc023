"""Fixtures: the fake GigE Vision camera (aravis_fake.py) and aravis cameras opened on it."""

from __future__ import annotations

import pytest
from aravis_fake import ADDRESS, VIEWS, FakeCamera, missing

from dropwatch.api import Polarity, RigContext


@pytest.fixture(scope="module")
def fake_camera(tmp_path_factory):
    why = missing()
    if why:
        pytest.skip(why)
    fake = FakeCamera(tmp_path_factory.mktemp("fake") / "fake-camera.log")
    fake.start()
    yield fake
    fake.kill()


@pytest.fixture
def fake(fake_camera):
    """The fake camera, running (a test that killed it gets it back for the next one)."""
    if fake_camera.proc is None:
        fake_camera.start()
    yield fake_camera
    if fake_camera.proc is None:
        fake_camera.start()



@pytest.fixture
def open_camera(registry, fake, tmp_path):
    """open_camera(views=…, shared=…, **settings): an aravis camera on the fake, closed at the
    test's end."""
    opened = []

    def build(views=VIEWS, shared=None, **settings):
        reg = registry.get("camera", "aravis")
        settings.setdefault("camera_id", ADDRESS)
        settings.setdefault("trigger", "software")
        if "gain_db" not in settings:  # the fake keeps its settings from one client to the next
            settings.setdefault("gain_raw", 0)
        settings.setdefault("exposure_us", 10_000.0)
        context = RigContext(polarity=Polarity.DARK, views=views, config_dir=tmp_path,
                             shared=shared)
        camera = reg.factory(reg.settings.model_validate(settings), context)
        opened.append(camera)
        return camera

    yield build
    for camera in opened:
        camera.close()
