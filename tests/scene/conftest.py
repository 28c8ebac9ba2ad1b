"""Scene fixtures: a fresh demo scene per test, on the session's coarse phantom."""

from __future__ import annotations

import pytest

from _igtl_peer import free_port


@pytest.fixture
def demo_model(phantom_coarse):
    """The demo room's scene (quick meshes) on the 2 mm phantom; each test gets its own (it is mutable)."""
    from carmnav.demo._stage_scene import demo_scene

    return demo_scene(phantom_coarse, quick=True)


@pytest.fixture
def server(demo_model):
    """A viser server of ``demo_model`` on a free local port, stopped after the test."""
    from carmnav.scene import serve

    srv = serve(demo_model, port=free_port())
    try:
        yield srv
    finally:
        srv.stop()
