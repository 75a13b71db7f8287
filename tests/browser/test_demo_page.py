"""``teelab demo`` reaches a page that shows an image with the shipped model's proposals."""

import time

import numpy as np
import pytest

from tests.browser import ui
from tests.browser.conftest import Server, run_teelab
from tests.browser.store_reads import StoreReader

pytestmark = pytest.mark.slow


def test_demo_page_shows_an_image_with_proposals(browser, tmp_path):
    started = time.monotonic()
    workspace = tmp_path / "demo"
    built = run_teelab("demo", "--workspace", workspace, "--no-serve", timeout=900)
    assert built.returncode == 0, built.stderr
    server = Server(workspace)
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    store = StoreReader(workspace)
    try:
        server.wait_ready()
        image_id = ui.sign_in(page, server.url, "newcomer")
        record = store.image(image_id)
        proposals = [s for s in record.shapes
                     if any(label.source == "model" for label in s.labels.values())]
        assert proposals, "the first image in the queue has no model proposals"
        _, with_overlay, bare = ui.measure_image(page, record.width, record.height)
        assert np.abs(with_overlay.astype(int) - bare.astype(int)).mean() > 1
        print(f"demo: workspace built and page with proposals shown in "
              f"{time.monotonic() - started:.0f} s ({len(proposals)} proposals on image {image_id})")
    finally:
        context.close()
        server.stop()
        store.close()
