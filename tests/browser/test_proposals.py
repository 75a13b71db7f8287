"""Reviewing a model's proposals in the label queue: images imported bare, the synthetic
labels stored as proposals with scores (as ``teelab predict`` output would be)."""

from __future__ import annotations

import json
import shutil

import pytest

from labeller.preannotate import import_predictions
from tests.browser import ui
from tests.browser.conftest import Server, run_teelab
from tests.browser.store_reads import StoreReader, garments, inner_point, mask_of

pytestmark = pytest.mark.slow
MIN_SCORE = 0.5


def _predictions(dataset, out):
    """The synthetic labels as a predictions folder: every annotation gets a score."""
    out.mkdir()
    for task in ("state", "layer", "parts"):
        doc = json.loads((dataset / f"{task}.json").read_text())
        for index, annotation in enumerate(doc["annotations"]):
            annotation["score"] = round(0.3 + 0.65 * ((index * 37) % 100) / 100, 3)
        (out / f"{task}.json").write_text(json.dumps(doc))
    shutil.copytree(dataset / "images", out / "images")


@pytest.fixture(scope="module")
def proposals(synth_dataset, tmp_path_factory, browser):
    root = tmp_path_factory.mktemp("proposals")
    workspace = root / "workspace"
    landed = run_teelab("import", synth_dataset / "images", "--workspace", workspace,
                        "--format", "images")
    assert landed.returncode == 0, landed.stderr
    _predictions(synth_dataset, root / "predictions")
    store = StoreReader(workspace)
    report = import_predictions(store.ws, root / "predictions", "synth-as-model")
    assert report.stored > 0, report.to_json()
    server = Server(workspace)
    server.wait_ready()
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    yield page, store, ui.sign_in(page, server.url, "paula")
    context.close()
    server.stop()
    store.close()


def test_label_queue_shows_proposals_with_scores(tmp_path, proposals):
    page, store, image_id = proposals
    record = store.image(image_id)
    assert record.status == "unreviewed"  # the label queue itself, not a fallback
    screen, _, _ = ui.measure_image(page, record.width, record.height)
    garment = max(garments(record), key=lambda g: g.area)
    x, y, _ = inner_point(mask_of(garment, record.width, record.height))
    page.mouse.click(*screen.to_screen(x, y))
    ui.wait_text(page, rf"Shape #{garment.id}\b")
    label = garment.labels["state"]
    assert label.status == "proposed" and label.source == "model"
    text = ui.panel_text(page)
    assert f"{label.score:.2f}" in text and "proposed" in text and "model" in text
    ui.close_notifications(page)
    ui.doc_shot(page, "ui-label.png", tmp_path)


def test_accept_all_above_min_score(proposals):
    page, store, image_id = proposals
    before = store.image(image_id)
    labels = [lb for s in before.shapes for lb in s.labels.values() if lb.status == "proposed"]
    assert any(lb.score >= MIN_SCORE for lb in labels) and any(lb.score < MIN_SCORE for lb in labels)
    ui.button(page, "Accept all above min score").click()
    after = store.wait_for(image_id, lambda r: r.version > before.version)
    for shape in after.shapes:
        for label in shape.labels.values():
            if label.score is not None and label.score >= MIN_SCORE:
                assert label.status == "accepted", (shape.id, label)
            elif label.score is not None:
                assert label.status == "proposed", (shape.id, label)


def test_done_marks_the_image_reviewed_and_moves_on(proposals):
    page, store, image_id = proposals
    ui.press(page, "Shift+N")
    assert ui.wait_image(page, other_than=image_id) != image_id
    assert store.wait_for(image_id, lambda r: r.status == "reviewed").status == "reviewed"
