"""Real headless Chromium (Debian's) driven by playwright, against a real ``teelab serve``."""

from __future__ import annotations

import os
import re
import socket
import statistics
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import REPO, run_teelab

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


def pytest_collection_modifyitems(items):
    for item in items:
        if "tests/browser/" in str(item.fspath).replace(os.sep, "/"):
            item.add_marker(pytest.mark.browser)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Server:
    """A ``teelab serve`` subprocess on a free loopback port."""

    def __init__(self, workspace: Path, *extra: str, host: str = "127.0.0.1",
                 env: dict | None = None) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}/?fixedDpr=1"
        self.log = workspace.parent / f"serve-{self.port}.log"
        self._log_handle = open(self.log, "w")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--workspace", str(workspace),
             "--host", host, "--port", str(self.port), *extra],
            cwd=REPO, stdout=self._log_handle, stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})

    def wait_ready(self, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise AssertionError(f"teelab serve exited: {self.log.read_text()}")
            try:  # a real HTTP request: a bare TCP probe makes the server log a bad handshake
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/", timeout=2):
                    return
            except OSError:
                time.sleep(0.2)
        raise AssertionError(f"teelab serve did not open port {self.port}: {self.log.read_text()}")

    def action_medians(self, user: str) -> dict[str, float]:
        """The server's own median milliseconds per UI action of ``user``, from the lines
        ``TEELAB_UI_TRACE=1`` makes it log."""
        times: dict[str, list[float]] = {}
        pattern = rf"teelab-ui: {re.escape(user)} (\w+) ([\d.]+) ms"
        for action, ms in re.findall(pattern, self.log.read_text()):
            times.setdefault(action, []).append(float(ms))
        return {action: statistics.median(values) for action, values in times.items()}

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log_handle.close()


@pytest.fixture
def start_server(tmp_path) -> Iterator:
    servers: list[Server] = []

    def start(workspace: Path | None = None, *extra: str, **kwargs) -> Server:
        server = Server(workspace or tmp_path / "workspace", *extra, **kwargs)
        servers.append(server)
        return server

    yield start
    for server in servers:
        server.stop()


# One playwright per test process: tests/security imports these fixtures, which pytest
# then sets up once per folder, and a second sync_playwright in one process fails.
_DRIVER: list = []


@pytest.fixture(scope="session")
def playwright_driver():
    # A missing chromium or playwright must fail the browser tests, never skip them.
    from playwright.sync_api import sync_playwright

    assert Path(CHROMIUM).exists(), f"{CHROMIUM} is missing: apt-get install chromium"
    if not _DRIVER:
        _DRIVER[:] = [sync_playwright().start(), 0]
    _DRIVER[1] += 1
    yield _DRIVER[0]
    _DRIVER[1] -= 1
    if _DRIVER[1] == 0:
        _DRIVER.pop(0).stop()
        _DRIVER.clear()


def _launched(driver, flags: list[str]) -> Iterator:
    browser = driver.chromium.launch(executable_path=CHROMIUM, args=flags, headless=True)
    yield browser
    browser.close()


@pytest.fixture(scope="session")
def browser(playwright_driver):
    yield from _launched(playwright_driver, CHROMIUM_FLAGS)


# DESIGN section 8's flags make Chromium composite in software and read the whole WebGL
# canvas back every frame (0.1-0.5 s here). Speed is also reported with WebGL drawn by
# SwiftShader, which is closer to a desktop browser with a GPU; functional tests keep DESIGN's.
GL_FLAGS = [flag for flag in CHROMIUM_FLAGS if flag != "--disable-gpu"] + [
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


@pytest.fixture(scope="session")
def gl_browser(playwright_driver):
    yield from _launched(playwright_driver, GL_FLAGS)


RENDERERS = {"design-flags": "browser", "swiftshader-gl": "gl_browser"}


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    yield page
    context.close()


# -- a synthetic workspace, one server and one signed-in page per test module -------------
@pytest.fixture(scope="session")
def synth_dataset(tmp_path_factory) -> Path:
    """One ``teelab synth`` dataset for the whole browser suite."""
    data = tmp_path_factory.mktemp("synth") / "data"
    made = run_teelab("synth", data, "--n", "6", "--seed", "7", "--scenes", "gaps,touching,pile")
    assert made.returncode == 0, made.stderr
    return data


@pytest.fixture(scope="module")
def synth_workspace(synth_dataset, tmp_path_factory) -> Path:
    """A fresh workspace per test module: ``teelab import`` of the synthetic dataset."""
    workspace = tmp_path_factory.mktemp("ui") / "workspace"
    landed = run_teelab("import", synth_dataset, "--workspace", workspace)
    assert landed.returncode == 0, landed.stderr
    return workspace


@pytest.fixture(scope="module")
def module_server(synth_workspace) -> Iterator[Server]:
    server = Server(synth_workspace)
    server.wait_ready()
    yield server
    server.stop()
