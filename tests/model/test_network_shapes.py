"""Output shapes of every head type and variant, and the decoders' arithmetic."""

import pytest
import torch

from model.net.anchors import make_anchors
from model.net.build import build_model
from model.net.heads import Detect, Pose
from model.net.tasks import TaskSpec

SPECS = [TaskSpec("boxes", "detect", ("a", "b", "c")),
         TaskSpec("masks", "segment", ("a", "b", "c", "d", "e")),
         TaskSpec("points", "pose", ("hand",), kpt_shape=(4, 3))]


@pytest.fixture(scope="module", params=["yolov8", "hyctas"])
def model(request):
    torch.manual_seed(0)
    return build_model(SPECS, "n", request.param)


@pytest.mark.parametrize("size", [320, 640])
def test_train_mode_outputs_raw_maps(model, size):
    model.train()
    with torch.no_grad():  # still train mode: the raw maps, without building a graph
        out = model(torch.rand(1, 3, size, size))
    anchors = sum((size // s) ** 2 for s in (8, 16, 32))
    for name, spec in zip(("boxes", "masks", "points"), SPECS, strict=True):
        feats = out[name]["feats"]
        assert [tuple(f.shape) for f in feats] == [
            (1, 64 + spec.num_classes, size // s, size // s) for s in (8, 16, 32)]
    assert set(out["boxes"]) == {"feats"}
    assert set(out["masks"]) == {"feats", "mask_coef", "proto"}
    assert tuple(out["masks"]["mask_coef"].shape) == (1, 32, anchors)
    assert tuple(out["masks"]["proto"].shape) == (1, 32, size // 4, size // 4)
    assert set(out["points"]) == {"feats", "kpts"}
    assert tuple(out["points"]["kpts"].shape) == (1, 12, anchors)


@pytest.mark.parametrize("size", [320, 640])
def test_eval_mode_outputs_decoded_predictions(model, size):
    model.eval()
    with torch.inference_mode():
        out = model(torch.rand(1, 3, size, size))
    anchors = sum((size // s) ** 2 for s in (8, 16, 32))
    assert set(out["boxes"]) == {"boxes", "scores"}
    assert tuple(out["boxes"]["boxes"].shape) == (1, anchors, 4)
    assert tuple(out["boxes"]["scores"].shape) == (1, anchors, 3)
    assert set(out["masks"]) == {"boxes", "scores", "mask_coef", "proto"}
    assert tuple(out["masks"]["mask_coef"].shape) == (1, anchors, 32)
    assert tuple(out["masks"]["proto"].shape) == (1, 32, size // 4, size // 4)
    assert tuple(out["points"]["kpts"].shape) == (1, anchors, 4, 3)
    scores = out["masks"]["scores"]
    assert scores.min() >= 0 and scores.max() <= 1
    boxes = out["boxes"]["boxes"]
    assert torch.all(boxes[..., 2] >= boxes[..., 0]) and torch.all(boxes[..., 3] >= boxes[..., 1])


def test_a_task_subset_runs_only_those_tasks(model):
    model.eval()
    with torch.inference_mode():
        out = model(torch.rand(1, 3, 64, 64), tasks=["points"])
    assert list(out) == ["points"]


def test_class_prior_bias_makes_fresh_scores_small():
    head = Detect(80, (64, 128, 256))
    # log(5 / 80 / 80^2) at stride 8: a fresh model says "almost surely nothing".
    assert torch.allclose(head.cls[0][-1].bias, torch.full((80,), -11.5366), atol=1e-3)
    assert torch.all(head.box[2][-1].bias == 1.0)


def test_dfl_decode_turns_one_hot_bins_into_pixel_distances():
    head = Detect(2, (16, 32, 64)).eval()
    shapes = [(2, 2), (1, 1), (1, 1)]
    raw = [torch.zeros(1, 66, h, w) for h, w in shapes]
    bins = torch.full((4, 16), -1e4)
    for side, k in enumerate((1, 2, 3, 4)):  # left, top, right, bottom in grid units
        bins[side, k] = 1e4
    raw[0][0, :64, 0, 1] = bins.flatten()  # first level, row 0, column 1; stride 8
    points, stride = make_anchors(shapes)
    boxes = head.decode_boxes(raw, points, stride)["boxes"]
    centre = torch.tensor([1.5, 0.5])
    expected = torch.cat((centre - torch.tensor([1.0, 2.0]), centre + torch.tensor([3.0, 4.0]))) * 8
    assert torch.allclose(boxes[0, 1], expected)


def test_pose_decode_follows_yolov8():
    head = Pose(1, (16, 32, 64), kpt_shape=(1, 3)).eval()
    points, stride = make_anchors([(1, 2), (1, 1), (1, 1)])
    raw = torch.zeros(1, 3, 4)
    raw[0, :, 1] = torch.tensor([0.25, -0.5, 0.0])  # anchor (1.5, 0.5) at stride 8
    kpts = head.decode_extra({"kpts": raw}, points, stride)["kpts"]
    assert torch.allclose(kpts[0, 1, 0], torch.tensor([(0.5 + 1.0) * 8, (-1.0 + 0.0) * 8, 0.5]))
