"""How quick the UI feels, measured in the browser on 1280 x 960 images with 10 instances.

Reported, never asserted (timings depend on the machine): each median is printed and the
numbers go into docs/readme-ui.md. The server's own share comes from its action trace.
"""

from __future__ import annotations

import statistics
import time

import pytest

from tests.browser import ui
from tests.browser.conftest import RENDERERS, Server, run_teelab
from tests.browser.datasets import stretched
from tests.browser.store_reads import StoreReader, clear_points

pytestmark = pytest.mark.slow
ROUNDS = 10


def ms(seconds: list[float]) -> str:
    return f"{statistics.median(seconds) * 1000:.0f} ms"


@pytest.fixture(scope="module")
def speed_server(synth_dataset, tmp_path_factory):
    root = tmp_path_factory.mktemp("speed")
    assert stretched(synth_dataset, root / "data") >= 3, "too few synthetic images with 10 shapes"
    landed = run_teelab("import", root / "data", "--workspace", root / "workspace")
    assert landed.returncode == 0, landed.stderr
    server = Server(root / "workspace", env={"TEELAB_UI_TRACE": "1"})
    server.wait_ready()
    yield server, root / "workspace"
    server.stop()


@pytest.mark.parametrize("renderer", RENDERERS)
def test_report_click_and_next_image_times(renderer, request, speed_server):
    browser = request.getfixturevalue(RENDERERS[renderer])
    server, workspace = speed_server
    user = f"speedy-{renderer}"
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    store = StoreReader(workspace)
    try:
        image_id = ui.sign_in(page, server.url, user)
        record = store.image(image_id)
        assert (record.width, record.height) == (1280, 960) and len(record.shapes) == 10
        screen, _, _ = ui.measure_image(page, record.width, record.height)
        targets = [(garment_id, screen.to_screen(x, y))
                   for garment_id, (x, y, depth) in clear_points(record).items() if depth >= 4]
        assert len(targets) >= 2
        order = [targets[i % len(targets)] for i in range(ROUNDS)]
        clicks = ui.time_clicks(page, order)
        paced = ui.time_clicks(page, order, pause_s=ui.PERSON_PAUSE_S)
        moves, drawn, paced_moves, paced_drawn = [], [], [], []
        shown = image_id
        for pause_s, named, painted in ((0.0, moves, drawn),
                                        (ui.PERSON_PAUSE_S, paced_moves, paced_drawn)):
            for _ in range(ROUNDS):
                if pause_s:
                    page.wait_for_timeout(pause_s * 1000)
                texture = ui.photo_texture(page)
                start = time.perf_counter()
                ui.press(page, "n")
                shown = ui.wait_image(page, other_than=shown)
                named.append(time.perf_counter() - start)
                ui.wait_photo_drawn(page, texture)
                painted.append(time.perf_counter() - start)
        served = server.action_medians(user)
        report = (f"click -> selection: median {ms(paced)} {ui.PERSON_PAUSE_S:g} s apart, "
                  f"{ms(clicks)} back to back (server {served.get('click', float('nan')):.1f} "
                  f"ms); next image: panel {ms(paced_moves)} and photo drawn "
                  f"{ms(paced_drawn)} {ui.PERSON_PAUSE_S:g} s apart, panel {ms(moves)} and "
                  f"photo {ms(drawn)} back to back (server "
                  f"{served.get('next_image', float('nan')):.1f} ms), {ROUNDS} rounds each")
        print(f"\n[ui speed, 1280x960, 10 instances, {renderer}] {report}")
        assert {len(clicks), len(paced), len(moves), len(drawn), len(paced_drawn)} == {ROUNDS}
    finally:
        store.close()
        context.close()
