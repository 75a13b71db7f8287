"""The side panels in a real browser: consistency findings and the review-errors queue,
the model panel, and export."""

from __future__ import annotations

import json

import pytest

from labeller.versions import register_model_version
from tests.browser import ui
from tests.browser.store_reads import StoreReader, clear_points, garments

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def store(synth_workspace):
    reader = StoreReader(synth_workspace)
    yield reader
    reader.close()


@pytest.fixture(scope="module")
def reviewer(browser, module_server):
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    image_id = ui.sign_in(page, module_server.url, "rita")
    yield page, image_id
    context.close()


def test_a_planted_error_is_listed_and_leads_the_review_errors_queue(tmp_path, reviewer, store):
    page, image_id = reviewer
    record = store.image(image_id)
    with_parts = {s.parent_id for s in record.shapes if s.task == "parts" and not s.rejected}
    garment = next(g for g in garments(record) if g.id in with_parts)
    x, y, _ = clear_points(record)[garment.id]
    screen, _, _ = ui.measure_image(page, record.width, record.height)
    page.mouse.click(*screen.to_screen(x, y))
    ui.wait_text(page, rf"Shape #{garment.id}\b")
    ui.press(page, "7")  # state: table; a table has no parts, so the parts become errors
    ui.wait_text(page, "part_on_table")
    assert store.image(image_id).error_count > 0
    # Another image first, then the review-errors queue brings this one back.
    ui.press(page, "n")
    ui.wait_image(page, other_than=image_id)
    ui.select_dropdown(page, "Mode", "review-errors")
    ui.wait_text(page, rf"image #{image_id}\b")
    ui.wait_text(page, "part_on_table")
    part = next(s for s in store.image(image_id).shapes if s.parent_id == garment.id)
    ui.close_notifications(page)
    page.get_by_role("button", name="part_on_table").first.click()
    ui.wait_text(page, rf"Shape #{part.id}\b|Shape #{garment.id}\b")
    ui.close_notifications(page)
    ui.doc_shot(page, "ui-review-errors.png", tmp_path)


def test_model_panel_names_the_active_model_and_plots_its_curves(tmp_path, browser, module_server,
                                                                 synth_workspace, store):
    run = synth_workspace / "runs" / "demo-run"
    run.mkdir(parents=True)
    rows = [{"epoch": e, "loss": 3.0 / (e + 1), "val/state/map50": 0.2 + 0.04 * e}
            for e in range(10)]
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    metrics = {"tasks": {"state": {"segm": {"map50": 0.612}}, "layer": {"segm": {"map50": 0.701}},
                         "parts": {"segm": {"map50": 0.433}}}}
    register_model_version(store.ws, "demo-v1", status="active", metrics=metrics,
                           meta={"run_dir": "runs/demo-run"})
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    try:
        page = context.new_page()
        ui.sign_in(page, module_server.url, "mona")
        ui.close_notifications(page)
        ui.open_folder(page, "Model")
        ui.wait_text(page, "demo-v1")
        text = ui.panel_text(page)
        for value in ("0.612", "0.701", "0.433"):
            assert value in text
        assert page.locator(".uplot").count() == 1  # the training curves
        ui.button(page, "Pre-annotate queue").click()
        ui.wait_text(page, "Pre-annotation is not available")
        ui.button(page, "Retrain now").click()
        ui.wait_text(page, "Retrain cannot start: model demo-v1 has no checkpoint")
        page.locator(".uplot").first.scroll_into_view_if_needed()
        ui.close_notifications(page)
        ui.doc_shot(page, "ui-model-panel.png", tmp_path)
    finally:
        context.close()


def test_export_writes_under_the_workspace_and_shows_counts(reviewer, synth_workspace):
    page, _ = reviewer
    ui.open_folder(page, "Export")
    ui.fill(page, "Name", "../from the ui")
    ui.button(page, "Export").click()
    ui.wait_text(page, "Exported to")
    out = synth_workspace / "exports" / "from-the-ui"  # the name made safe, never a path
    assert (out / "state.json").is_file() and (out / "export.json").is_file()
    written = json.loads((out / "state.json").read_text())
    ui.wait_text(page, rf"images\s+{len(written['images'])}\b")
