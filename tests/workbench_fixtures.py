"""Shared constants and fixtures of the workbench tests (unit and browser).

A test module takes a fixture by binding it at module level (``app = workbench_fixtures.app``):
module fixtures win over the conftest plugin ``walk_sites`` (whose ``square`` is a site with its
candidate grid, not a site).
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from planner.params import PlanParameters
from planner.site.model import Site, load_site
from workbench.app import App, AppOptions, running_app
from workbench.screenshot import CHROMIUM, FLAGS

#: The square sample's parameters in the tests: at 10 m overlap it has a 3-standpoint plan.
SQUARE = PlanParameters(min_overlap_m=10.0)
#: In-process planning without debounce (unit tests drive the callbacks from Python).
FAST = AppOptions(backend="thread", debounce_s=0.0, time_limit_s=20.0)
#: Browser tests: the page size and the process backend the app has by default.
VIEWPORT = {"width": 960, "height": 600}
E2E = AppOptions(backend="process", debounce_s=0.3, time_limit_s=20.0)


@pytest.fixture(scope="module")
def square(samples: Path) -> Site:
    return load_site(samples / "square.geojson")


@pytest.fixture
def app(square: Site) -> Iterator[App]:
    """The square in a thread-backend app, its first plan done."""
    with running_app(square, params=SQUARE, options=FAST) as a:
        assert a.wait_idle(120), "the initial plan did not arrive"
        yield a


@pytest.fixture(scope="module")
def e2e_app(samples: Path) -> Iterator[App]:
    """The square in a process-backend app for a browser test module, its first plan done."""
    site = load_site(samples / "square.geojson")
    with running_app(site, params=SQUARE, options=E2E) as a:
        assert a.wait_idle(120), "the initial plan did not arrive"
        yield a


@contextlib.contextmanager
def second_tab() -> Iterator[Any]:
    """A second viser server to host a second session of one app.

    Each browser tab gets its own scene and GUI; two sessions drawing into one server's scene
    would replace each other's nodes (they use the same names), so a test that wants two
    isolated sessions of one app gives the second one this server as its target.
    """
    import socket

    import viser

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = int(sock.getsockname()[1])
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        yield server
    finally:
        server.stop()


@contextlib.contextmanager
def chromium(viewport: dict[str, int] | None = None) -> Iterator[Any]:
    """A headless Debian chromium (software WebGL flags) as a Playwright persistent context."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        ctx = pw.chromium.launch_persistent_context(
            profile,
            headless=True,
            executable_path=str(CHROMIUM),
            args=FLAGS,
            viewport=viewport or VIEWPORT,
        )
        try:
            yield ctx
        finally:
            ctx.close()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """One chromium for a browser test module."""
    with chromium() as ctx:
        yield ctx
