"""How quick the UI feels, measured in the browser on 1280 x 960 images with 10 instances.

Reported, never asserted (timings depend on the machine): each median is printed and the
numbers go into docs/readme-ui.md. The server's own share comes from its action trace.
"""

from __future__ import annotations

import re
import statistics
import time

import numpy as np
import pytest

from tests.browser import ui
from tests.browser.conftest import Server, run_teelab
from tests.browser.datasets import stretched
from tests.browser.store_reads import StoreReader, garments, inner_point, mask_of

pytestmark = pytest.mark.slow
ROUNDS = 10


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


def _server_medians(log: str) -> dict[str, float]:
    times: dict[str, list[float]] = {}
    for action, ms in re.findall(r"teelab-ui: speedy (\w+) ([\d.]+) ms", log):
        times.setdefault(action, []).append(float(ms))
    return {action: statistics.median(values) for action, values in times.items()}


def test_report_click_and_next_image_times(browser, speed_server):
    server, workspace = speed_server
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    store = StoreReader(workspace)
    try:
        image_id = ui.sign_in(page, server.url, "speedy")
        record = store.image(image_id)
        assert (record.width, record.height) == (1280, 960) and len(record.shapes) == 10
        screen, _, _ = ui.measure_image(page, record.width, record.height)
        masks = {g.id: mask_of(g, record.width, record.height) for g in garments(record)}
        targets = []
        for garment_id, mask in masks.items():
            others = np.zeros_like(mask)
            for other_id, other in masks.items():
                if other_id != garment_id:
                    others |= other
            x, y, depth = inner_point(mask, others)
            if depth >= 4:
                targets.append((garment_id, screen.to_screen(x, y)))
        assert len(targets) >= 2
        clicks = []
        for round_ in range(ROUNDS):
            garment_id, point = targets[round_ % len(targets)]
            if round_ and targets[(round_ - 1) % len(targets)][0] == garment_id:
                ui.press(page, "Escape")  # one garment only: clear, so each click selects
                ui.wait_text(page, "Click a shape to select it")
            start = time.perf_counter()
            page.mouse.click(*point)
            ui.wait_text(page, rf"Shape #{garment_id}\b")
            clicks.append(time.perf_counter() - start)
        moves = []
        shown = image_id
        for _ in range(ROUNDS):
            start = time.perf_counter()
            ui.press(page, "n")
            shown = ui.wait_image(page, other_than=shown)
            moves.append(time.perf_counter() - start)
        served = _server_medians(server.log.read_text())
        report = (f"click -> selection: median {statistics.median(clicks) * 1000:.0f} ms "
                  f"(server {served.get('click', float('nan')):.1f} ms); next image: median "
                  f"{statistics.median(moves) * 1000:.0f} ms (server "
                  f"{served.get('next_image', float('nan')):.1f} ms), {ROUNDS} rounds each")
        print(f"\n[ui speed, 1280x960, 10 instances] {report}")
        assert len(clicks) == len(moves) == ROUNDS
    finally:
        store.close()
        context.close()
