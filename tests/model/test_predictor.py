"""Predictor on a stand-in model that returns a known eval-mode output."""

import numpy as np
import pytest
import torch

from common.errors import TeelabError
from model.net.tasks import TaskSpec
from model.predictor import Instance, Predictor

IMGSZ = 64
ANCHORS = 84  # 8*8 + 4*4 + 2*2


class KnownOutputModel(torch.nn.Module):
    """Says the same thing of every image: a segment instance whose box is ``box`` (input
    pixels), a duplicate of it with a lower score, a low-score box, and for the detect task
    one box of class 1. Records whether it ran under inference mode."""

    def __init__(self, box: list[float]):
        super().__init__()
        self.specs = {"garment": TaskSpec("garment", "segment", ("flat", "strip")),
                      "side": TaskSpec("side", "detect", ("left", "right"))}
        self.box = torch.tensor(box)
        self.weight = torch.nn.Parameter(torch.zeros(1))
        self.inference_mode_seen = []
        self.batch_sizes = []

    def forward(self, images, tasks=None):
        self.inference_mode_seen.append(torch.is_inference_mode_enabled())
        self.batch_sizes.append(images.shape[0])
        batch = images.shape[0]
        boxes = torch.zeros(batch, ANCHORS, 4)
        boxes[:, :, 2:] = 1.0
        boxes[:, 0] = self.box
        boxes[:, 1] = self.box + torch.tensor([1.0, 0.0, 1.0, 0.0])
        boxes[:, 2] = torch.tensor([0.0, 0.0, 10.0, 10.0])
        scores = torch.full((batch, ANCHORS, 2), 0.01)
        scores[:, 0, 1], scores[:, 1, 1], scores[:, 2, 0] = 0.9, 0.8, 0.1
        proto = torch.full((batch, 32, IMGSZ // 4, IMGSZ // 4), 10.0)  # "everything" prototype
        coef = torch.zeros(batch, ANCHORS, 32)
        coef[:, :, 0] = 1.0
        outputs = {"garment": {"boxes": boxes, "scores": scores, "mask_coef": coef, "proto": proto},
                   "side": {"boxes": boxes.clone(), "scores": scores.flip(-1)}}
        return {name: out for name, out in outputs.items() if tasks is None or name in tasks}


def test_instances_come_back_in_original_pixels():
    # 100 x 200 (h x w) original -> ratio 0.32, 32 rows of image, 16 px pad on top.
    original_box = np.array([40.0, 20.0, 120.0, 80.0])
    input_box = (original_box * 0.32 + np.array([0, 16, 0, 16])).tolist()
    model = KnownOutputModel(input_box)
    predictor = Predictor(model, imgsz=IMGSZ, batch_size=2)
    images = [np.zeros((100, 200, 3), dtype=np.uint8) for _ in range(3)]
    results = predictor.predict(images)
    ran = predictor.model  # the Predictor runs its own inference copy of the model
    assert len(results) == 3 and ran.batch_sizes == [2, 1]
    assert all(ran.inference_mode_seen)
    for per_task in results:
        assert set(per_task) == {"garment", "side"}
        (garment,) = per_task["garment"]  # the duplicate is suppressed, the 0.1 box dropped
        assert isinstance(garment, Instance)
        assert (garment.class_id, garment.class_name) == (1, "strip")
        assert garment.score == pytest.approx(0.9)
        assert np.allclose(garment.box, original_box, atol=1e-3)
        assert garment.mask.shape == (100, 200) and garment.mask.dtype == bool
        assert garment.mask.sum() == 80 * 60 and garment.mask[20:80, 40:120].all()
        assert garment.polygon.dtype == np.float32
        assert garment.polygon.min(0).tolist() == [40, 20] and garment.polygon.max(0).tolist() == [119, 79]
        (side,) = per_task["side"]
        assert (side.class_name, round(side.score, 2)) == ("left", 0.9)
        assert side.polygon.shape == (4, 2) and side.mask.sum() == 80 * 60


def test_one_image_task_subset_and_conf():
    model = KnownOutputModel([10.0, 20.0, 30.0, 40.0])
    predictor = Predictor(model, imgsz=IMGSZ, conf=0.85)
    (result,) = predictor.predict(np.zeros((64, 64, 3), dtype=np.uint8), tasks=["garment"])
    assert list(result) == ["garment"] and len(result["garment"]) == 1
    assert np.allclose(result["garment"][0].box, [10, 20, 30, 40])


def test_bad_input_is_refused_in_one_line():
    predictor = Predictor(KnownOutputModel([0.0, 0.0, 5.0, 5.0]), imgsz=IMGSZ)
    with pytest.raises(TeelabError, match="image 1: expected a uint8"):
        predictor.predict([np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8, 3), np.float32)])
    with pytest.raises(TeelabError, match="unknown tasks parts"):
        predictor.predict(np.zeros((8, 8, 3), np.uint8), tasks=["parts"])
    with pytest.raises(TeelabError, match="multiple of 32"):
        Predictor(KnownOutputModel([0.0, 0.0, 5.0, 5.0]), imgsz=100)


def test_checkpoint_path_and_model_give_the_same_instances(tmp_path):
    from model.checkpoint import save_checkpoint
    from model.net.build import build_model

    torch.manual_seed(0)
    specs = [TaskSpec("garment", "segment", ("flat", "strip")),
             TaskSpec("side", "detect", ("left",)),
             TaskSpec("hand", "pose", ("hand",), kpt_shape=(3, 3))]
    model = build_model(specs, scale="n", head="yolov8").eval()
    save_checkpoint(model, tmp_path / "tiny", {"imgsz": IMGSZ})
    image = np.random.default_rng(0).integers(0, 255, (50, 90, 3), dtype=np.uint8)

    from_path = Predictor(tmp_path / "tiny", conf=0.0, max_det=20)
    assert from_path.imgsz == IMGSZ
    (a,) = from_path.predict(image)
    (b,) = Predictor(model, imgsz=IMGSZ, conf=0.0, max_det=20).predict(image)
    assert set(a) == {"garment", "side", "hand"}
    for task in a:
        assert 0 < len(a[task]) == len(b[task]) <= 20
        for x, y in zip(a[task], b[task], strict=True):
            assert x.box == y.box and x.score == y.score and np.array_equal(x.mask, y.mask)
            assert 0 <= x.box[0] <= x.box[2] <= 90 and 0 <= x.box[1] <= x.box[3] <= 50
            assert x.mask.shape == (50, 90)
    assert a["hand"][0].keypoints.shape == (3, 3) and a["garment"][0].keypoints is None


def _instance(box, score=0.9):
    return Instance(0, "a", score, tuple(box), np.zeros((0, 2), np.float32), np.zeros((1, 1), bool))


def test_match_instances_is_one_to_one_by_iou():
    from model.instance_match import match_instances

    state = [_instance([0, 0, 10, 10]), _instance([20, 0, 30, 10]), _instance([0, 20, 10, 30])]
    # Layers 1 and 2 both overlap state 0 (IoU 0.9 and 1.0): the better one gets it and
    # layer 1 stays unmatched; layer 3 overlaps nothing.
    layer = [_instance([21, 0, 31, 10]), _instance([0, 0, 9, 10]), _instance([0, 0, 10, 10]),
             _instance([50, 50, 60, 60])]
    assert match_instances(layer, state) == [1, None, 0, None]
    assert match_instances([], state) == [] and match_instances(layer, []) == [None] * 4


def test_review_predictions_add_margins_mask_quality_low_guesses_and_pooled_features():
    model = KnownOutputModel([10.0, 20.0, 30.0, 40.0])
    predictor = Predictor(model, imgsz=IMGSZ)
    image = np.zeros((64, 64, 3), dtype=np.uint8)
    (plain,) = predictor.predict(image)
    (review,) = predictor.predict_for_review([image])
    for task in ("garment", "side"):
        assert [(i.class_id, i.score, i.box) for i in review.instances[task]] == \
            [(i.class_id, i.score, i.box) for i in plain[task]]
    (garment,) = review.instances["garment"]
    assert garment.margin == pytest.approx(0.9 - 0.01)  # best class less the second best
    assert garment.mask_quality > 0.99  # logits of 10: every pixel clearly in
    assert plain["garment"][0].mask_quality == 1.0  # a plain predict skips the quality pass
    # The 0.1 box is under conf (0.25) but over LOW_CONF: counted, not proposed.
    assert review.low_confidence == {"garment": 1, "side": 1}
    assert review.pooled is None  # this stand-in has no backbone

    from model.net.build import build_model

    torch.manual_seed(0)
    real = build_model([TaskSpec("garment", "segment", ("flat", "strip"))], scale="n").eval()
    (pooled,) = Predictor(real, imgsz=IMGSZ).predict_for_review([image])
    assert pooled.pooled.shape == (sum(real.backbone.out_channels),)
    assert np.isfinite(pooled.pooled).all()
