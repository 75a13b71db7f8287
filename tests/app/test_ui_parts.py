"""The UI's small pure pieces: hotkeys, sign-in checks, export names, model metrics,
polygon edits and the pile order."""

import json

import numpy as np
import pytest

from app.ui import auth
from app.ui.drawing import flat_ring, nearest_on_edges
from app.ui.export_panel import export_name, result_markdown
from app.ui.hotkeys import CAMERA_KEYS, HOTKEYS, help_markdown
from app.ui.model_panel import map50_per_task, read_curves
from app.ui.queue_panel import progress_markdown
from app.ui.server import check_bind
from app.ui.store_views import pile_top_first
from app.ui.views import ImageView, LabelView, ShapeView
from common.errors import TeelabError
from labeller.records import LabelRecord, ShapeRecord


def test_no_hotkey_moves_the_camera_and_help_lists_every_action():
    assert not {h.key for h in HOTKEYS} & CAMERA_KEYS
    keys = {(h.key, h.modifier) for h in HOTKEYS}
    assert len(keys) == len(HOTKEYS), "two commands share a key"
    for needed in [("N", None), ("P", None), ("Y", None), ("X", None), ("Z", None),
                   ("Z", "shift"), ("T", None), ("H", None), ("delete", None), ("enter", None),
                   ("escape", None), *((str(n), None) for n in range(1, 10))]:
        assert needed in keys, needed
    text = help_markdown()
    for hotkey in HOTKEYS:
        if hotkey.action != "set_class_number":
            assert hotkey.label in text
    assert "1 … 9" in text


def test_token_and_name_checks():
    assert auth.token_matches("abc", "abc")
    assert not auth.token_matches("abd", "abc") and not auth.token_matches(None, "abc")
    assert auth.clean_name("  Ana B. ") == "Ana B."
    assert auth.clean_name("") is None and auth.clean_name("<script>") is None
    assert auth.clean_name("x" * 65) is None


def test_public_bind_needs_a_token():
    check_bind("127.0.0.1", None)
    check_bind("0.0.0.0", "t" * 16)
    with pytest.raises(TeelabError, match="at least 16 characters"):
        check_bind("0.0.0.0", "t" * 15)
    with pytest.raises(TeelabError, match="needs an access token"):
        check_bind("0.0.0.0", None)


def test_export_names_never_leave_the_exports_folder():
    assert export_name("../../etc") == "etc"
    assert export_name("/abs/path") == "abs-path"
    assert export_name("my export 1") == "my-export-1"
    assert export_name("..").startswith("export-")  # nothing left: a dated name
    text = result_markdown("/w/exports/a", {"images": 3, "annotations": {"state": 7}})
    assert "| images | 3 |" in text and "| annotations state | 7 |" in text


def test_model_metrics_and_curves(tmp_path):
    evals = {"tasks": {"state": {"segm": {"map50": 0.5}, "bbox": {"map50": 0.6}}}}
    assert map50_per_task(evals, ["state", "layer"]) == {"state": 0.5}
    assert map50_per_task({"state": 0.25, "layer": {"map50": 0.75}}, ["state", "layer"]) == {
        "state": 0.25, "layer": 0.75}
    assert map50_per_task({"state": True}, ["state"]) == {}
    lines = [json.dumps({"epoch": e, "loss": 1.0 / (e + 1), "val": {"state": e / 10}})
             for e in range(4)]
    (tmp_path / "metrics.jsonl").write_text("\n".join(lines) + "\nnot json\n")
    curves = read_curves(tmp_path / "metrics.jsonl")
    assert set(curves) == {"loss", "val/state"} and curves["val/state"] == [0.0, 0.1, 0.2, 0.3]
    assert read_curves(tmp_path / "missing.jsonl") == {}


def test_progress_counts_by_split():
    text = progress_markdown({"train": (3, 8), "val": (1, 2)})
    assert "| train | 3 / 8 |" in text and "| **all** | **4 / 10** |" in text


def test_nearest_edge_and_flat_ring():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    edge, point, distance = nearest_on_edges(square, 5.0, -2.0)
    assert edge == 0 and np.allclose(point, [5, 0]) and distance == pytest.approx(2.0)
    edge, point, _ = nearest_on_edges(square, 11.0, 4.0)
    assert edge == 1 and np.allclose(point, [10, 4])
    assert flat_ring([(1.234, 2.0), (3.0, 4.5678)]) == [1.23, 2.0, 3.0, 4.57]


def _garment(shape_id, layer_order=None, layer=None):
    labels = {"layer": LabelRecord("layer", layer, 0, "import", "accepted", None, None, None,
                                   None)} if layer else {}
    return ShapeRecord(shape_id, "state", [], None, layer_order, "import", "accepted", None,
                       None, None, 0.0, (0, 0, 0, 0), labels)


def test_pile_order_puts_set_orders_then_top_before_occluded():
    shapes = [_garment(1, layer="occluded"), _garment(2, layer="top"), _garment(3, 0),
              _garment(4, 1)]
    assert pile_top_first(shapes, "layer") == [3, 4, 2, 1]


def test_parts_sort_above_garments_in_every_view():
    ring = np.zeros((3, 2))
    label = LabelView("state", "flat", None, "import", "accepted")
    garment = ShapeView(1, "state", [ring], {"state": label}, order=5)
    part = ShapeView(2, "parts", [ring], {"parts": LabelView("parts", "sleeve", None, "import",
                                                             "accepted")}, parent_id=1)
    view = ImageView(1, 0, "a.jpg", 4, 4, "train", "unreviewed", np.zeros((4, 4, 3), np.uint8),
                     [part, garment])
    assert [s.shape_id for s in view.shapes_for("all")] == [1, 2]
    assert [s.shape_id for s in view.shapes_for("parts")] == [2]
