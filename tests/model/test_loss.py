"""The loss on head outputs built by hand (train-mode format of model/net/heads.py)."""

import math

import pytest
import torch

from model.net.anchors import make_anchors
from model.net.tasks import TaskSpec
from model.train.multitask_loss import MultiTaskLoss

IMGSZ = 64
SHAPES = [(8, 8), (4, 4), (2, 2)]
ANCHORS = sum(h * w for h, w in SHAPES)

SPECS = {
    "garment": TaskSpec("garment", "segment", ("a", "b", "c")),
    "box": TaskSpec("box", "detect", ("x", "y")),
    "kp": TaskSpec("kp", "pose", ("person",), kpt_shape=(3, 3)),
}


def make_output(spec: TaskSpec, batch: int, seed: int = 0) -> dict:
    generator = torch.Generator().manual_seed(seed)
    channels = 64 + spec.num_classes
    output = {"feats": [torch.randn(batch, channels, h, w, generator=generator).requires_grad_()
                        for h, w in SHAPES]}
    if spec.type == "segment":
        output["mask_coef"] = torch.randn(batch, 32, ANCHORS, generator=generator).requires_grad_()
        output["proto"] = torch.randn(batch, 32, IMGSZ // 4, IMGSZ // 4,
                                      generator=generator).requires_grad_()
    if spec.type == "pose":
        output["kpts"] = torch.randn(batch, 9, ANCHORS, generator=generator).requires_grad_()
    return output


def make_targets(spec: TaskSpec, labelled: list[bool], boxes_per_image: list[list[list[float]]],
                 classes_per_image: list[list[int]]) -> dict:
    batch_idx, boxes, classes = [], [], []
    for i, (image_boxes, image_classes) in enumerate(zip(boxes_per_image, classes_per_image,
                                                         strict=True)):
        batch_idx += [i] * len(image_boxes)
        boxes += image_boxes
        classes += image_classes
    boxes_t = torch.tensor(boxes, dtype=torch.float32).view(-1, 4)
    target = {"labelled": torch.tensor(labelled), "batch_idx": torch.tensor(batch_idx, dtype=torch.long),
              "cls": torch.tensor(classes, dtype=torch.long), "boxes": boxes_t}
    if spec.type == "segment":
        masks = torch.zeros(len(boxes), IMGSZ // 4, IMGSZ // 4, dtype=torch.uint8)
        for k, (x1, y1, x2, y2) in enumerate((boxes_t / 4).round().long().tolist()):
            masks[k, y1:y2, x1 + 1:x2] = 1  # a little narrower than the box
        target["masks"] = masks
    if spec.type == "pose":
        centre = (boxes_t[:, :2] + boxes_t[:, 2:]) / 2
        points = torch.stack([centre, boxes_t[:, :2] + 2, boxes_t[:, 2:] - 2], dim=1)
        visibility = torch.tensor([2.0, 2.0, 0.0]).expand(len(boxes), 3)[..., None]
        target["keypoints"] = torch.cat((points, visibility), dim=-1)
    return target


BOXES = [[[4.0, 4.0, 40.0, 30.0], [30.0, 20.0, 60.0, 60.0]],
         [[10.0, 10.0, 50.0, 50.0]],
         [[0.0, 32.0, 28.0, 62.0]]]
CLASSES = [[0, 1], [1], [0]]


def _batch(tasks: dict, batch: int = 3) -> dict:
    return {"images": torch.zeros(batch, 3, IMGSZ, IMGSZ), "tasks": tasks}


def _subset(output: dict, keep: list[int]) -> dict:
    return {key: [f[keep] for f in value] if key == "feats" else value[keep]
            for key, value in output.items()}


@pytest.mark.parametrize("task", ["garment", "box", "kp"])
def test_unlabelled_image_contributes_exactly_nothing(task):
    spec = SPECS[task]
    loss_fn = MultiTaskLoss({task: spec})
    output = make_output(spec, 3)
    targets = make_targets(spec, [True, False, True], BOXES, CLASSES)
    total, report = loss_fn({task: output}, _batch({task: targets}))
    total.backward()
    assert math.isfinite(total.item()) and total.item() > 0
    assert set(report[task]) == set(loss_fn.task_losses[task].components)
    # The unlabelled image's outputs get no gradient at all; the others do.
    for feat in output["feats"]:
        assert feat.grad[1].abs().sum() == 0 and feat.grad[0].abs().sum() > 0

    # Changing what the unlabelled image predicts, and its targets, changes nothing.
    changed = make_output(spec, 3, seed=0)
    with torch.no_grad():
        for value in changed.values():
            for t in value if isinstance(value, list) else [value]:
                t[1] = torch.randn_like(t[1]) * 5
    other_boxes = [BOXES[0], [[1.0, 1.0, 20.0, 20.0], [5.0, 5.0, 60.0, 60.0]], BOXES[2]]
    other_targets = make_targets(spec, [True, False, True], other_boxes, [[0, 1], [0, 0], [0]])
    total_changed, _ = loss_fn({task: changed}, _batch({task: other_targets}))
    assert torch.equal(total_changed.detach(), total.detach())

    # And the loss equals that of the batch of labelled images only (same normalisation).
    alone_targets = make_targets(spec, [True, True], [BOXES[0], BOXES[2]], [CLASSES[0], CLASSES[2]])
    alone, _ = loss_fn({task: _subset(output, [0, 2])}, _batch({task: alone_targets}, 2))
    assert torch.allclose(alone, total, rtol=1e-6)


def test_labelled_image_without_garments_is_a_negative():
    spec = SPECS["box"]
    loss_fn = MultiTaskLoss({"box": spec})
    output = make_output(spec, 3)
    no_garments = [BOXES[0], [], BOXES[2]]
    classes = [CLASSES[0], [], CLASSES[2]]
    as_negative, _ = loss_fn({"box": output},
                             _batch({"box": make_targets(spec, [True, True, True], no_garments, classes)}))
    as_unlabelled, _ = loss_fn({"box": output},
                               _batch({"box": make_targets(spec, [True, False, True], no_garments, classes)}))
    assert as_negative.item() > as_unlabelled.item()


def test_no_labelled_image_gives_zero_loss_with_clean_gradients():
    loss_fn = MultiTaskLoss(SPECS)
    outputs = {name: make_output(spec, 3) for name, spec in SPECS.items()}
    tasks = {name: make_targets(spec, [False, False, False], BOXES, CLASSES)
             for name, spec in SPECS.items() if name != "kp"}  # kp absent: unlabelled too
    total, report = loss_fn(outputs, _batch(tasks))
    assert total.item() == 0.0 and all(v == 0.0 for parts in report.values() for v in parts.values())
    total.backward()
    for output in outputs.values():
        for value in output.values():
            for t in value if isinstance(value, list) else [value]:
                assert t.grad is not None and torch.equal(t.grad, torch.zeros_like(t.grad))


def test_partly_labelled_multitask_batch_has_finite_gradients_and_weights():
    outputs = {name: make_output(spec, 3, seed=i) for i, (name, spec) in enumerate(SPECS.items())}
    tasks = {"garment": make_targets(SPECS["garment"], [True, True, False], BOXES, CLASSES),
             "box": make_targets(SPECS["box"], [False, True, False], BOXES, CLASSES),
             "kp": make_targets(SPECS["kp"], [True, False, True], BOXES, [[0, 0], [0], [0]])}
    total, report = MultiTaskLoss(SPECS)(outputs, _batch(tasks))
    total.backward()
    for output in outputs.values():
        for value in output.values():
            for t in value if isinstance(value, list) else [value]:
                assert torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0
    assert set(report["kp"]) == {"box", "cls", "dfl", "pose", "kobj"}
    assert set(report["garment"]) == {"box", "cls", "dfl", "seg"}
    assert math.isclose(total.item(), sum(sum(parts.values()) for parts in report.values()), rel_tol=1e-5)

    weighted, _ = MultiTaskLoss(SPECS, weights={"box": 0.0, "kp": 2.0})(outputs, _batch(tasks))
    expected = sum(report["garment"].values()) + 2 * sum(report["kp"].values())
    assert math.isclose(weighted.item(), expected, rel_tol=1e-5)


def _perfect_dense_outputs(spec: TaskSpec, box: list[float]) -> dict:
    """Outputs whose every anchor predicts ``box`` exactly, with keypoints/masks to match."""
    points, strides = make_anchors(SHAPES)
    output = make_output(spec, 1)
    if spec.type == "pose":
        target = make_targets(spec, [True], [[box]], [[0]])["keypoints"][0, :, :2]   # (K, 2)
        raw = (target[None] / strides[:, :, None] - points[:, None, :] + 0.5) / 2     # (A, K, 2)
        kpts = torch.cat((raw, torch.full((ANCHORS, 3, 1), 4.0)), dim=-1)
        output["kpts"] = kpts.permute(1, 2, 0).reshape(1, 9, ANCHORS).requires_grad_()
    if spec.type == "segment":
        mask = make_targets(spec, [True], [[box]], [[0]])["masks"][0].float()
        proto = torch.zeros(1, 32, IMGSZ // 4, IMGSZ // 4)
        proto[0, 0] = 30.0 * (2 * mask - 1)
        coef = torch.zeros(1, 32, ANCHORS)
        coef[0, 0] = 1.0
        output["proto"], output["mask_coef"] = proto.requires_grad_(), coef.requires_grad_()
    return output


def test_pose_loss_vanishes_when_keypoints_are_exact():
    spec = SPECS["kp"]
    box = [8.0, 8.0, 56.0, 48.0]
    exact = _perfect_dense_outputs(spec, box)
    targets = make_targets(spec, [True], [[box]], [[0]])
    _, report = MultiTaskLoss({"kp": spec})({"kp": exact}, _batch({"kp": targets}, 1))
    assert report["kp"]["pose"] < 1e-6
    wrong = dict(exact, kpts=exact["kpts"].detach() + 0.7)
    _, report_wrong = MultiTaskLoss({"kp": spec})({"kp": wrong}, _batch({"kp": targets}, 1))
    assert report_wrong["kp"]["pose"] > 0.1


def test_mask_loss_small_for_matching_masks_and_large_for_inverted():
    spec = SPECS["garment"]
    box = [8.0, 8.0, 56.0, 48.0]
    good = _perfect_dense_outputs(spec, box)
    targets = make_targets(spec, [True], [[box]], [[0]])
    loss_fn = MultiTaskLoss({"garment": spec})
    _, report = loss_fn({"garment": good}, _batch({"garment": targets}, 1))
    inverted = dict(good, proto=-good["proto"].detach())
    _, report_bad = loss_fn({"garment": inverted}, _batch({"garment": targets}, 1))
    assert report["garment"]["seg"] < 1e-6
    # Inside the box every pixel is wrong by 30 logits: BCE ~30 per pixel, times gain 7.5.
    assert report_bad["garment"]["seg"] == pytest.approx(30 * 7.5, rel=0.01)


def test_unknown_weights_and_channel_mismatch_are_refused():
    from common.errors import TeelabError
    with pytest.raises(TeelabError, match="unknown tasks: nope"):
        MultiTaskLoss(SPECS, weights={"nope": 1.0})
    wrong = TaskSpec("box", "detect", ("x", "y", "z"))
    with pytest.raises(TeelabError, match="channels"):
        MultiTaskLoss({"box": wrong})({"box": make_output(SPECS["box"], 1)},
                                      _batch({"box": make_targets(wrong, [True], [[]], [[]])}, 1))
