"""Class 6 of issue 14: pre-auth starvation. 100 websockets that connect as a viser client
would and then never answer hold no server thread: an honest sign-in in real Chromium
still takes under a second of server time."""

from __future__ import annotations

import time

import msgspec
import pytest
import viser
import zstandard
from viser import _messages
from websockets.sync.client import connect

from tests.browser import ui
from tests.browser.conftest import browser, playwright_driver, start_server  # noqa: F401
from tests.conftest import run_teelab
from tests.security.hostile import annotation, good_images, state_file

pytestmark = [pytest.mark.browser, pytest.mark.slow]
TOKEN = "a-long-enough-token-1234"
SILENT = 100


def _silent_client(port: int):
    """A websocket that says what a browser says first (viser counts a client as connected
    at its first camera message), then never answers the server again."""
    socket = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                     max_size=None, open_timeout=30)
    camera = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, -1.0), fov=1.0, near=0.01, far=100.0,
        image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, -1.0, 0.0))
    socket.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
    return socket


def _server_share(port: int) -> float:
    """Seconds the server takes to put the token prompt before a client that answers its
    local-storage read at once: an honest sign-in's first step, without a browser's own
    cost (which, on a loaded 2-core machine, is seconds)."""
    socket = _silent_client(port)
    start = time.perf_counter()
    try:
        while time.perf_counter() - start < 60:
            raw = socket.recv(timeout=60)
            inner, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
            batch = msgspec.msgpack.decode(
                zstandard.ZstdDecompressor().decompress(raw[16:16 + packed], inner))
            for message in batch["messages"]:
                if message["type"] == "LocalStorageGetItemRequestMessage":
                    answer = _messages.LocalStorageGetItemResponseMessage(
                        value=None, error=None, request_uuid=message["request_uuid"])
                    socket.send(msgspec.msgpack.encode(answer.as_serializable_dict()))
                elif message["type"] == "GuiTextMessage" and message["props"]["label"] == "Token":
                    return time.perf_counter() - start
        raise AssertionError("no token prompt in 60 s")
    finally:
        socket.close()


def _sign_in(browser, url: str) -> dict[str, float]:  # noqa: F811
    """Seconds of each step of a first sign-in that waits on the server: from the page's
    websocket opening to the token prompt, from Enter to the name prompt, from Start
    labelling to the first image."""
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        page = context.new_page()
        page.goto(url)
        ui.wait_text(page, "Connected")
        steps, start = {}, time.perf_counter()
        ui.wait_text(page, "needs an access token")
        steps["token prompt"] = time.perf_counter() - start
        ui.fill(page, "Token", TOKEN)
        start = time.perf_counter()
        ui.button(page, "Enter").click()
        ui.wait_text(page, "Annotator name")
        steps["name prompt"] = time.perf_counter() - start
        ui.fill(page, "Annotator name", "alice")
        start = time.perf_counter()
        ui.button(page, "Start labelling").click()
        ui.wait_image(page)
        steps["first image"] = time.perf_counter() - start
        return steps
    finally:
        context.close()


def test_silent_clients_do_not_delay_an_honest_sign_in(tmp_path, browser, start_server):  # noqa: F811
    data = tmp_path / "data"
    state_file(data, good_images(data, ["a.png", "b.png"]), [annotation(1, 1)])
    assert run_teelab("import", "data", "--workspace", "ws", cwd=tmp_path).returncode == 0
    server = start_server(tmp_path / "ws", env={"TEELAB_TOKEN": TOKEN})
    server.wait_ready()
    alone = _sign_in(browser, server.url)
    sockets = [_silent_client(server.port) for _ in range(SILENT)]
    try:
        time.sleep(5.0)  # all connected, each waiting for its local storage to answer
        share = _server_share(server.port)
        crowded = _sign_in(browser, server.url)
        assert all(s.protocol.state.name == "OPEN" for s in sockets)  # still there, silent
    finally:
        for socket in sockets:
            socket.close()
    print(f"\n[sign-in] alone: {alone}; beside {SILENT} silent sockets: {crowded}; the "
          f"server's share of the token prompt beside them: {share:.3f} s")
    # On 69fe63f each silent socket held one of viser's 32 threads for 10 s: the honest
    # client's token prompt came 10-30 s late, in Chromium and on the raw socket alike.
    assert share < 1.0
    # Chromium's own steps take seconds on a loaded 2-core machine even alone (software
    # WebGL), so the browser bound is far below the old delay rather than 1 s.
    assert crowded["token prompt"] < 5.0
