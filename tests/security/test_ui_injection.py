"""Class 1 of issue 14: stored script injection. Hostile file names and class names (from
a workspace ``schema.json``) are in the store; real Chromium signs in, selects the shape,
exports; no script from the data runs, and the names are shown as text."""

from __future__ import annotations

import json

import pytest

from tests.browser import ui
from tests.browser.conftest import browser, playwright_driver, start_server  # noqa: F401
from tests.conftest import run_teelab
from tests.security.hostile import H, W, entry, state_file, write_image

pytestmark = [pytest.mark.browser, pytest.mark.slow]

# Each sets window.__pwned where a browser runs it (React drops inline handlers such as
# onerror; a srcdoc iframe is same-origin and runs its script; a javascript: link runs
# when clicked).
FILE_NAME = "<iframe srcdoc='<script>parent.__pwned=1</script>'></iframe>[x](javascript:parent.__pwned=2).png"
TWIN_NAME = FILE_NAME.upper().replace("JAVASCRIPT", "javascript").replace(".PNG", ".png")
CLASS_NAME = "<img src=x onerror=window.__pwned=3><iframe srcdoc='<script>parent.__pwned=4</script>'>"
STATE = ["flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table"]


def _hostile_workspace(tmp_path):
    data = tmp_path / "data"
    write_image(data / "images" / FILE_NAME, 1)
    write_image(data / "images" / TWIN_NAME, 2)  # same name but for case: export renames it
    state_file(data, [entry(1, FILE_NAME)], [
        {"id": 1, "image_id": 1, "category_id": 8, "iscrowd": 0, "area": 2000,
         "segmentation": [[1, 1, W - 1, 1, W - 1, H - 1, 1, H - 1]], "bbox": [1, 1, 62, 46]}])
    doc = json.loads((data / "state.json").read_text())
    doc["categories"] = [{"id": i + 1, "name": n} for i, n in enumerate([*STATE, CLASS_NAME])]
    (data / "state.json").write_text(json.dumps(doc))
    (tmp_path / "ws").mkdir()
    (tmp_path / "ws" / "schema.json").write_text(json.dumps({"tasks": [
        {"name": "state", "type": "segment", "classes": [*STATE, CLASS_NAME]}]}))
    result = run_teelab("import", "data", "--workspace", "ws", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    return tmp_path / "ws"


def test_hostile_names_show_as_text_and_run_nothing(tmp_path, browser, start_server):  # noqa: F811
    server = start_server(_hostile_workspace(tmp_path))
    server.wait_ready()
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    dialogs: list[str] = []
    page.on("dialog", lambda dialog: (dialogs.append(dialog.message), dialog.dismiss()))
    try:
        ui.sign_in(page, server.url, "alice")
        ui.wait_text(page, "shapes")
        ui.close_notifications(page)
        box = page.locator("canvas").first.bounding_box()
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        ui.wait_text(page, r"Shape #\d+")
        ui.open_folder(page, "Export")
        ui.fill(page, "Name", "hostile")
        ui.button(page, "Export").click()
        ui.wait_text(page, "Exported to")
        for link in page.get_by_role("link").all():  # a link the data made must not run
            if "javascript" in (link.get_attribute("href") or ""):
                link.click()
        page.wait_for_timeout(500)
        text = ui.panel_text(page)
        assert page.evaluate("() => window.__pwned") is None
        assert dialogs == []
        assert page.locator("iframe").count() == 0
        assert FILE_NAME in text                     # the queue panel's image line
        assert CLASS_NAME in text                    # the selection's label table
        assert TWIN_NAME in text                     # the export panel's renamed row
    finally:
        context.close()
