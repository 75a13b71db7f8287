"""The cropped parts mode at prediction: which garments get a crop, where a part found in a
crop lands in the image, and how the crops' parts join the whole image's. A stand-in model
with known outputs, so every pixel is known."""

import json

import numpy as np
import pytest
import torch

from common.errors import TeelabError
from model.checkpoint import read_meta, save_checkpoint
from model.mask_crops import MaskCrop
from model.net.tasks import TaskSpec
from model.parts_crops import CROP_MARGIN, crop_window, garments_to_crop, merge_views
from model.predictor import Instance, Predictor
from model.ship import main as ship_main

IMGSZ, CROP = 64, 32
STATE = TaskSpec("state", "segment", ("flat", "table"))
PARTS = TaskSpec("parts", "segment", ("collar", "sleeve"))


def _anchors(size: int) -> int:
    return sum((size // s) ** 2 for s in (8, 16, 32))


class GarmentsAndPartsModel(torch.nn.Module):
    """On a whole image (``IMGSZ``): garment A (0.9), garment B (0.7), a table (0.95), and a
    0.1 garment. For parts, on any input: a collar (0.6) filling input pixels 8..16 x 10..20
    (inside both crops' letterboxed content), and a 0.1 sleeve. Masks fill their boxes.
    Records each call."""

    def __init__(self, garment_a: list[float], garment_b: list[float], table: list[float]):
        super().__init__()
        self.specs = {"state": STATE, "parts": PARTS}
        self.garments = torch.tensor([garment_a, garment_b, table, [0.0, 0.0, 9.0, 9.0]])
        self.weight = torch.nn.Parameter(torch.zeros(1))
        self.calls: list[tuple[tuple[str, ...], tuple[int, ...]]] = []

    @staticmethod
    def _output(batch: int, size: int, boxes: torch.Tensor, classes: list[int], scores: list[float]):
        anchors = _anchors(size)
        out_boxes = torch.zeros(batch, anchors, 4)
        out_boxes[:, :, 2:] = 1.0
        out_scores = torch.full((batch, anchors, 2), 0.001)
        for k, (cls, score) in enumerate(zip(classes, scores, strict=True)):
            out_boxes[:, k] = boxes[k]
            out_scores[:, k, cls] = score
        coef = torch.zeros(batch, anchors, 32)
        coef[:, :, 0] = 1.0
        proto = torch.full((batch, 32, size // 4, size // 4), 10.0)
        return {"boxes": out_boxes, "scores": out_scores, "mask_coef": coef, "proto": proto}

    def forward(self, images, tasks=None):
        tasks = tuple(tasks or self.specs)
        self.calls.append((tasks, tuple(images.shape)))
        batch, size = images.shape[0], images.shape[-1]
        out = {}
        if "state" in tasks:
            out["state"] = self._output(batch, size, self.garments, [0, 0, 1, 0], [0.9, 0.7, 0.95, 0.1])
        if "parts" in tasks:
            parts = torch.tensor([[8.0, 10.0, 16.0, 20.0], [0.0, 0.0, 4.0, 4.0]])
            out["parts"] = self._output(batch, size, parts, [0, 1], [0.6, 0.1])
        return out


def _model() -> GarmentsAndPartsModel:
    # A 128 x 128 image letterboxes to 64 at ratio 0.5, no pad: input = original / 2.
    return GarmentsAndPartsModel([10.0, 10.0, 30.0, 20.0], [40.0, 30.0, 60.0, 60.0],
                                 [0.0, 0.0, 64.0, 64.0])


def _expected_collar(garment_box_in_input: list[float]) -> tuple[float, float, float, float]:
    """Where the stand-in's collar (crop input 8..16 x 10..20) lies in the 128 px image."""
    box = [2.0 * v for v in garment_box_in_input]
    x0, y0, x1, y1 = crop_window(box, CROP_MARGIN, 128, 128)
    ratio = min(CROP / (y1 - y0), CROP / (x1 - x0))
    new_w, new_h = round((x1 - x0) * ratio), round((y1 - y0) * ratio)
    pad_x, pad_y = (CROP - new_w) // 2, (CROP - new_h) // 2
    return ((8 - pad_x) / ratio + x0, (10 - pad_y) / ratio + y0,
            (16 - pad_x) / ratio + x0, (20 - pad_y) / ratio + y0)


WHOLE_IMAGE_COLLAR = [16.0, 20.0, 32.0, 40.0]  # input pixels 8..16 x 10..20, times 2


def test_parts_come_from_the_image_and_each_garments_crop_and_land_where_the_crop_was():
    predictor = Predictor(_model(), imgsz=IMGSZ, parts_crops=CROP)
    assert predictor.parts_crops == CROP
    (result,) = predictor.predict(np.zeros((128, 128, 3), np.uint8))
    calls = predictor.model.calls
    # The whole image runs every task; one batch of crops (A and B, not the table) runs parts only.
    assert calls == [(("state", "parts"), (1, 3, IMGSZ, IMGSZ)), (("parts",), (2, 3, CROP, CROP))]
    assert [(g.class_name, round(g.score, 2)) for g in result["state"]] == [("table", 0.95), ("flat", 0.9), ("flat", 0.7)]
    parts = result["parts"]  # the 0.1 sleeves fall under conf
    assert [(p.class_name, round(p.score, 2)) for p in parts] == [("collar", 0.6)] * 3
    assert np.allclose(parts[0].box, WHOLE_IMAGE_COLLAR)  # the image's view first at equal scores
    collars = parts[1:]
    for part, garment in zip(collars, ([10.0, 10.0, 30.0, 20.0], [40.0, 30.0, 60.0, 60.0]), strict=True):
        expected = _expected_collar(garment)
        assert np.allclose(part.box, expected, atol=1e-3)
        mask = part.mask
        assert mask.shape == (128, 128)
        rows, cols = np.nonzero(mask)
        # The mask fills the part's box: the pixels whose centres lie inside it.
        assert cols.min() == int(np.ceil(expected[0] - 0.5)) and cols.max() == int(np.ceil(expected[2] - 0.5)) - 1
        assert rows.min() == int(np.ceil(expected[1] - 0.5)) and rows.max() == int(np.ceil(expected[3] - 0.5)) - 1
        assert part.rle["size"] == [128, 128]


def test_asking_for_parts_alone_still_crops_and_returns_only_parts():
    predictor = Predictor(_model(), imgsz=IMGSZ, parts_crops=CROP, conf=0.05)
    (result,) = predictor.predict(np.zeros((128, 128, 3), np.uint8), tasks=["parts"])
    assert list(result) == ["parts"]
    # conf 0.05 lets the 0.1 sleeves through (the whole image's and each crop's, each at its
    # view's top-left corner, so none repeats another); the 0.1 garment still gets no crop
    # (floor 0.25).
    assert sorted(p.class_name for p in result["parts"]) == ["collar"] * 3 + ["sleeve"] * 3
    assert [call[0] for call in predictor.model.calls] == [("parts", "state"), ("parts",)]
    assert predictor.model.calls[-1] == (("parts",), (2, 3, CROP, CROP))


def test_without_crops_parts_come_from_the_whole_image():
    predictor = Predictor(_model(), imgsz=IMGSZ, parts_crops=0)
    (result,) = predictor.predict(np.zeros((128, 128, 3), np.uint8))
    assert predictor.model.calls == [(("state", "parts"), (1, 3, IMGSZ, IMGSZ))]
    assert np.allclose(result["parts"][0].box, [16.0, 20.0, 32.0, 40.0])  # input pixels x 2


def test_review_counts_the_crops_low_guesses():
    predictor = Predictor(_model(), imgsz=IMGSZ, parts_crops=CROP)
    (review,) = predictor.predict_for_review([np.zeros((128, 128, 3), np.uint8)])
    assert [p.class_name for p in review.instances["parts"]] == ["collar"] * 3
    assert review.low_confidence["parts"] == 3  # one 0.1 sleeve in the image and in each crop
    assert review.instances["parts"][0].mask_quality > 0.99


def _garment(mask: np.ndarray, score: float, name: str = "flat") -> Instance:
    rows, cols = np.nonzero(mask)
    box = (float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1))
    return Instance(0, name, score, box, crop=MaskCrop(mask, 0, 0, mask.shape))


def test_garments_to_crop_skips_weak_tables_and_second_views():
    def block(r0, r1, c0, c1):
        mask = np.zeros((40, 40), bool)
        mask[r0:r1, c0:c1] = True
        return mask

    best = _garment(block(0, 20, 0, 20), 0.9)
    again = _garment(block(0, 20, 2, 20), 0.8)  # 90 % of the best's pixels: the same garment
    beside = _garment(block(0, 20, 12, 32), 0.7)  # overlaps the best, but only a third: another
    table = _garment(block(0, 40, 0, 40), 0.95, "table")
    weak = _garment(block(25, 40, 25, 40), 0.2)
    kept = garments_to_crop([table, best, again, beside, weak])
    assert kept == [best, beside]
    assert garments_to_crop([best, beside], limit=1) == [best]
    assert garments_to_crop([weak], floor=0.1) == [weak]


def test_crop_window_grows_by_the_margin_and_stays_in_the_image():
    assert crop_window([20, 10, 40, 30], 0.15, 100, 100) == (17, 7, 43, 33)
    assert crop_window([0, 0, 40, 30], 0.15, 41, 31) == (0, 0, 41, 31)
    assert crop_window([99.5, 5, 100, 30], 0.15, 100, 100) is None  # 1 px wide at the edge


def test_the_crop_size_ships_with_the_checkpoint_and_is_the_predictors_default(tmp_path):
    from model.net.build import build_model

    torch.manual_seed(0)
    model = build_model([STATE, PARTS], scale="n", head="yolov8").eval()
    save_checkpoint(model, tmp_path / "trained", {"imgsz": IMGSZ})
    assert Predictor(tmp_path / "trained").parts_crops == 0
    assert ship_main([str(tmp_path / "trained"), str(tmp_path / "ship"), "--parts-crops", "96"]) == 0
    assert read_meta(tmp_path / "ship")["parts_crops_imgsz"] == 96
    assert Predictor(tmp_path / "ship").parts_crops == 96
    assert Predictor(tmp_path / "ship", parts_crops=0).parts_crops == 0  # asked for: what was asked
    assert ship_main([str(tmp_path / "ship"), str(tmp_path / "kept")]) == 0
    assert read_meta(tmp_path / "kept")["parts_crops_imgsz"] == 96  # shipping again keeps it
    assert ship_main([str(tmp_path / "ship"), str(tmp_path / "off"), "--parts-crops", "0"]) == 0
    assert "parts_crops_imgsz" not in read_meta(tmp_path / "off")
    with pytest.raises(SystemExit):  # refused before anything is written
        ship_main([str(tmp_path / "ship"), str(tmp_path / "bad"), "--parts-crops", "100"])
    assert not (tmp_path / "bad.json").exists()
    with pytest.raises(TeelabError, match="multiple of 32"):
        Predictor(tmp_path / "ship", parts_crops=100)
    one_task = build_model([PARTS], scale="n", head="yolov8").eval()
    with pytest.raises(TeelabError, match="parts crops need segment tasks state and parts"):
        Predictor(one_task, imgsz=IMGSZ, parts_crops=CROP)


def test_merging_the_views_drops_a_part_found_twice_and_keeps_other_classes():
    def part(r0, r1, c0, c1, score, class_id=0):
        mask = np.zeros((40, 40), bool)
        mask[r0:r1, c0:c1] = True
        return Instance(class_id, "collar" if class_id == 0 else "sleeve", score,
                        (float(c0), float(r0), float(c1), float(r1)), crop=MaskCrop(mask, 0, 0, mask.shape))

    whole = part(0, 10, 0, 10, 0.5)
    from_crop = part(0, 10, 1, 10, 0.7)  # 90 % of the same pixels, scored higher
    other_class = part(0, 10, 0, 10, 0.4, class_id=1)  # the same pixels, another class
    apart = part(20, 30, 20, 30, 0.3)
    assert merge_views([whole, from_crop, other_class, apart], limit=10) == [from_crop, other_class, apart]
    assert merge_views([whole, apart], limit=1) == [whole]


def test_an_onnx_graph_keeps_crops_only_at_its_own_size(tmp_path):
    from model.net.build import build_model
    from model.onnx_export import export_onnx

    torch.manual_seed(0)
    model = build_model([STATE, PARTS], scale="n", head="yolov8").eval()
    for name, crops in (("other", 32), ("same", 64)):
        save_checkpoint(model, tmp_path / name, {"imgsz": 64, "parts_crops_imgsz": crops})
        export_onnx(model, read_meta(tmp_path / name), tmp_path / f"{name}-graph.onnx")
    assert "parts_crops_imgsz" not in json.loads((tmp_path / "other-graph.json").read_text())
    assert Predictor(tmp_path / "other-graph.onnx").parts_crops == 0
    assert Predictor(tmp_path / "same-graph.onnx").parts_crops == 64
    with pytest.raises(TeelabError, match="this ONNX graph runs at 64 px only"):
        Predictor(tmp_path / "other-graph.onnx", parts_crops=32)
