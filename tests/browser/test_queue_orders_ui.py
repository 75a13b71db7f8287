"""The learning queue orders in a real browser: ``teelab serve --queue ORDER`` starts there,
the queue panel says which order is active, the mode list switches it, and the model panel
shows the actions per reviewed image each version's proposals needed."""

from __future__ import annotations

import pytest

from labeller.versions import register_model_version
from labeller.workspace import Workspace
from tests.browser import ui
from tests.queue_store import clustered

pytestmark = pytest.mark.slow


def test_serve_starts_in_the_chosen_order_and_the_panel_names_it(start_server, page, tmp_path):
    workspace = tmp_path / "workspace"
    with Workspace.create(workspace) as ws:
        register_model_version(ws, "v1", status="active")
        ids = clustered(ws, tmp_path)  # a3 is the least sure image; b and c look unlike a1
    server = start_server(workspace, "--queue", "uncertain")
    server.wait_ready()
    assert ui.sign_in(page, server.url, "una") == ids["a3"]
    ui.wait_text(page, "Order: uncertain: unreviewed images the model was least sure of")
    ui.select_dropdown(page, "Mode", "diverse")
    ui.wait_text(page, "Order: diverse: unreviewed images most unlike those already reviewed")
    assert ui.wait_image(page, other_than=ids["a3"]) in (ids["b1"], ids["b2"], ids["c1"])
    ui.open_folder(page, "Model")
    # a1's review: one action ("done") on v1's proposals.
    ui.wait_text(page, r"v1\s+active\s+1\.00\s+1")
    assert "serving" in server.log.read_text() and "queue order uncertain" in server.log.read_text()
