"""The shared-geometry variant: state and layer on one neck and instance head, a class branch each.

What must hold: the two tasks' boxes and masks are one tensor by construction; checkpoints
record the grouping and rebuild it; converting a separate model keeps the first task's
geometry and every task's class branch; the loss pairs a garment's state and layer
instances by annotation id and gives each task its own class at the same positives.
"""

from __future__ import annotations

import json

import pytest
import torch

from common.errors import TeelabError
from model.checkpoint import load_checkpoint, save_checkpoint
from model.compose import set_head, share_geometry
from model.net.build import build_model
from model.net.tasks import TaskSpec
from model.train.multitask_loss import MultiTaskLoss
from model.train.shared_geometry_loss import SharedGeometryLoss, collect_garments

STATE = TaskSpec("state", "segment", ("flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table"))
LAYER = TaskSpec("layer", "segment", ("top", "occluded"))
PARTS = TaskSpec("parts", "segment", ("collar", "sleeve", "top-half", "bottom-half"))
IMGSZ = 64


@pytest.fixture(autouse=True)
def one_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def shared_model(head: str = "yolov8"):
    torch.manual_seed(0)
    return build_model([STATE, LAYER, PARTS], "n", head, shared_geometry=[["state", "layer"]])


def test_state_and_layer_get_one_box_and_mask_per_anchor():
    model = shared_model().eval()
    assert list(model.tasks) == ["state+layer", "parts"]
    assert list(model.specs) == ["state", "layer", "parts"] and model.shared_geometry == [["state", "layer"]]
    images = torch.rand(2, 3, IMGSZ, IMGSZ)
    with torch.no_grad():
        out = model(images)
    for key in ("boxes", "mask_coef", "proto"):
        assert torch.equal(out["state"][key], out["layer"][key])
    assert out["state"]["scores"].shape[-1] == 7 and out["layer"]["scores"].shape[-1] == 2
    assert not torch.equal(out["state"]["boxes"], out["parts"]["boxes"])  # parts keeps its own
    model.train()
    raw = model(images)
    for state_level, layer_level in zip(raw["state"]["feats"], raw["layer"]["feats"], strict=True):
        assert torch.equal(state_level[:, :64], layer_level[:, :64])
        assert state_level.shape[1] == 64 + 7 and layer_level.shape[1] == 64 + 2
    # Asked for one task, the shared branch gives only that one.
    assert list(model.eval()(images, tasks=["layer"])) == ["layer"]


def test_separate_branches_disagree_on_shapes_which_sharing_rules_out():
    torch.manual_seed(0)
    separate = build_model([STATE, LAYER], "n", "yolov8").eval()
    with torch.no_grad():
        out = separate(torch.rand(1, 3, IMGSZ, IMGSZ))
    assert not torch.equal(out["state"]["boxes"], out["layer"]["boxes"])


def test_checkpoint_records_the_group_and_rebuilds_it(tmp_path):
    model = shared_model().eval()
    _, json_path = save_checkpoint(model, tmp_path / "shared", {"imgsz": IMGSZ})
    meta = json.loads(json_path.read_text())
    assert meta["shared_geometry"] == [["state", "layer"]]
    assert [task["head"] for task in meta["tasks"]] == ["yolov8", "yolov8", "yolov8"]
    loaded, _ = load_checkpoint(tmp_path / "shared")
    assert loaded.shared_geometry == [["state", "layer"]]
    images = torch.rand(1, 3, IMGSZ, IMGSZ)
    with torch.no_grad():
        before, after = model(images), loaded(images)
    for task in ("state", "layer", "parts"):
        assert torch.equal(before[task]["scores"], after[task]["scores"])

    meta["shared_geometry"] = [["state", "grip"]]
    json_path.write_text(json.dumps(meta))
    with pytest.raises(TeelabError, match="no task grip"):
        load_checkpoint(tmp_path / "shared")
    meta["shared_geometry"] = "state,layer"
    json_path.write_text(json.dumps(meta))
    with pytest.raises(TeelabError, match="list of task-name lists"):
        load_checkpoint(tmp_path / "shared")


def test_an_old_checkpoint_without_the_key_has_separate_branches(tmp_path):
    torch.manual_seed(0)
    _, json_path = save_checkpoint(build_model([STATE, LAYER], "n", "yolov8"), tmp_path / "old")
    meta = json.loads(json_path.read_text())
    assert meta.pop("shared_geometry") == []
    json_path.write_text(json.dumps(meta))
    assert list(load_checkpoint(tmp_path / "old")[0].tasks) == ["state", "layer"]


def test_sharing_keeps_the_first_tasks_geometry_and_each_class_branch():
    torch.manual_seed(0)
    separate = build_model([STATE, PARTS, LAYER], "n", "yolov8").eval()
    images = torch.rand(1, 3, IMGSZ, IMGSZ)
    with torch.no_grad():
        before = separate(images)
    layer_cls = {k: v.clone() for k, v in separate.tasks["layer"].head.cls.state_dict().items()}
    model = share_geometry(separate, ["state", "layer"])
    assert list(model.tasks) == ["state+layer", "parts"]
    with torch.no_grad():
        after = model(images)
    for key in ("boxes", "scores", "mask_coef", "proto"):
        assert torch.equal(before["state"][key], after["state"][key])
        assert torch.equal(before["parts"][key], after["parts"][key])
    assert torch.equal(after["layer"]["boxes"], before["state"]["boxes"])
    shared_cls = model.tasks["state+layer"].head.cls["layer"].state_dict()
    assert all(torch.equal(shared_cls[k], v) for k, v in layer_cls.items())
    # The group keeps one head: a task of it cannot change head alone.
    with pytest.raises(TeelabError, match="shares its branch"):
        set_head(model, "layer", "hyctas")
    with pytest.raises(TeelabError, match="only segment tasks"):
        build_model([STATE, TaskSpec("boxes", "detect", ("a",))], "n", "yolov8",
                    shared_geometry=[["state", "boxes"]])


def rows(batch_idx, cls, boxes, ann_id, piece=None, size=IMGSZ // 4):
    """A task batch whose instances are boxes, their masks the filled boxes."""
    masks = torch.zeros(len(cls), size, size, dtype=torch.uint8)
    for k, (x1, y1, x2, y2) in enumerate(boxes):
        masks[k, int(y1) // 4:int(y2) // 4, int(x1) // 4:int(x2) // 4] = 1
    return {"batch_idx": torch.tensor(batch_idx), "cls": torch.tensor(cls),
            "boxes": torch.tensor(boxes, dtype=torch.float32), "masks": masks,
            "ann_id": torch.tensor(ann_id), "piece": torch.tensor(piece or [0] * len(cls))}


LEFT, RIGHT, TABLE = [4.0, 8.0, 28.0, 56.0], [36.0, 8.0, 60.0, 56.0], [0.0, 0.0, 64.0, 64.0]


def garment_labels():
    """Image 0: two garments (state and layer crossed) and a table with no layer; image 1
    labelled for state only. The layer rows come in another order than the state rows."""
    state = rows([0, 0, 0, 1], [1, 0, 6, 2], [LEFT, RIGHT, TABLE, LEFT], [11, 12, 13, 21])
    layer = rows([0, 0], [0, 1], [RIGHT, LEFT], [12, 11])
    return {"state": {**state, "labelled": torch.tensor([True, True])},
            "layer": {**layer, "labelled": torch.tensor([True, False])}}


def test_a_garments_state_and_layer_are_one_instance():
    labels = garment_labels()
    labelled = {task: labels[task]["labelled"] for task in ("state", "layer")}
    garments = collect_garments(["state", "layer"], labels, labelled, (16, 16), torch.device("cpu"))
    assert garments.batch_idx.tolist() == [0, 0, 0, 1]  # four garments, not six instances
    assert garments.labels["state"].tolist() == [1, 0, 6, 2]
    assert garments.labels["layer"].tolist() == [1, 0, -1, -1]  # the table has no layer
    # A layer annotation whose id names no state annotation is a garment of its own.
    labels["layer"]["ann_id"] = torch.tensor([12, 99])
    garments = collect_garments(["state", "layer"], labels, labelled, (16, 16), torch.device("cpu"))
    assert garments.labels["layer"].tolist() == [-1, 0, -1, -1, 1]
    # The same id in another mosaic piece is another garment.
    labels["layer"]["ann_id"], labels["layer"]["piece"] = torch.tensor([12, 11]), torch.tensor([0, 1])
    garments = collect_garments(["state", "layer"], labels, labelled, (16, 16), torch.device("cpu"))
    assert garments.labels["layer"].tolist() == [-1, 0, -1, -1, 1]


def class_targets(model, labels):
    images = torch.rand(2, 3, IMGSZ, IMGSZ, generator=torch.Generator().manual_seed(3))
    outputs = model.train()(images)
    loss = SharedGeometryLoss([STATE, LAYER])
    return loss.targets({t: outputs[t] for t in ("state", "layer")}, labels)


def test_each_task_is_taught_its_own_class_at_the_shared_positives():
    model = shared_model()
    found = class_targets(model, garment_labels())
    shapes = found.shapes
    assert shapes.foreground.any()
    garment_of = found.padded.rows.gather(1, shapes.gt_index)                  # (b, A) garment row
    state_of = torch.tensor([1, 0, 6, 2])[garment_of]
    layer_of = torch.tensor([1, 0, -1, -1])[garment_of]
    for task, wanted in (("state", state_of), ("layer", layer_of)):
        targets = found.classes[task]
        assert torch.equal(targets.foreground, shapes.foreground)
        hot = targets.scores.argmax(dim=-1)
        positive = shapes.foreground & (wanted >= 0)
        assert torch.equal(hot[positive], wanted[positive])
        assert (targets.scores.sum(dim=-1)[shapes.foreground & (wanted < 0)] == 0).all()
        assert (targets.scores.sum(dim=-1)[~shapes.foreground] == 0).all()
    assert found.labelled["layer"].tolist() == [True, False]

    # Swapping one garment's layer class moves its layer targets and nothing of state's.
    swapped = garment_labels()
    swapped["layer"]["cls"] = torch.tensor([0, 0])  # the left garment: occluded -> top
    again = class_targets(model, swapped)
    left = again.shapes.foreground & (again.padded.rows.gather(1, again.shapes.gt_index) == 0)
    assert left.any()
    assert (again.classes["layer"].scores[left].argmax(dim=-1) == 0).all()
    assert (again.classes["state"].scores[left].argmax(dim=-1) == 1).all()
    assert not torch.equal(again.classes["layer"].scores, found.classes["layer"].scores)


def test_the_loss_reports_the_group_once_and_trains_both_class_branches():
    model = shared_model()
    labels = garment_labels()
    labels["parts"] = {"labelled": torch.tensor([False, False]), "batch_idx": torch.zeros(0, dtype=torch.long),
                       "cls": torch.zeros(0, dtype=torch.long), "boxes": torch.zeros(0, 4),
                       "masks": torch.zeros(0, 16, 16, dtype=torch.uint8)}
    batch = {"images": torch.rand(2, 3, IMGSZ, IMGSZ), "tasks": labels}
    total, report = MultiTaskLoss(model)(model.train()(batch["images"]), batch)
    assert set(report["state+layer"]) == {"box", "dfl", "seg"}
    assert set(report["state"]) == {"cls"} and set(report["layer"]) == {"cls"}
    assert report["state"]["cls"] > 0 and report["layer"]["cls"] > 0 and report["state+layer"]["seg"] > 0
    total.backward()
    head = model.tasks["state+layer"].head
    for part in (head.box, head.coef, head.proto, head.cls["state"], head.cls["layer"]):
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())
    # Without annotation ids the loss cannot pair a garment's instances, and says so.
    for task in ("state", "layer"):
        del labels[task]["ann_id"]
    with pytest.raises(TeelabError, match="annotation id"):
        MultiTaskLoss(model)(model(batch["images"]), batch)


def test_the_batch_carries_the_annotation_ids_that_pair_a_garment(tmp_path):
    from model.data.data_index import specs_from_folder
    from model.data.datasets import MultiTaskDataset, collate
    from tests.dataset_factory import make_dataset

    make_dataset(tmp_path, n=2, garments=2)
    specs = specs_from_folder(tmp_path, ["state", "layer"])
    batch = collate([MultiTaskDataset(tmp_path, specs, imgsz=IMGSZ, split=None)[i] for i in (0, 1)])
    state, layer = batch["tasks"]["state"], batch["tasks"]["layer"]
    assert state["ann_id"].tolist() == layer["ann_id"].tolist() == [1, 2, 3, 4]
    assert state["piece"].tolist() == [0, 0, 0, 0]
    garments = collect_garments(["state", "layer"], batch["tasks"],
                                {t: batch["tasks"][t]["labelled"] for t in ("state", "layer")},
                                tuple(state["masks"].shape[-2:]), torch.device("cpu"))
    assert len(garments.batch_idx) == 4
    assert garments.labels["layer"].tolist() == layer["cls"].tolist()


def test_the_predictor_gives_every_layer_instance_the_shape_of_a_state_instance():
    import numpy as np

    from model.predictor import Predictor

    model = shared_model().eval()
    with torch.no_grad():  # confident everywhere, so that NMS has many boxes to choose from
        for task in ("state", "layer"):
            for level in model.tasks["state+layer"].head.cls[task]:
                level[-1].bias.fill_(2.0)
    images = [np.random.default_rng(k).integers(0, 255, (IMGSZ, IMGSZ, 3), dtype=np.uint8)
              for k in range(2)]
    for result in Predictor(model, imgsz=IMGSZ, conf=0.25).predict(images):
        assert result["layer"] and len(result["layer"]) <= len(result["state"])
        shapes = {(inst.box, inst.mask.tobytes()) for inst in result["state"]}
        assert all((inst.box, inst.mask.tobytes()) in shapes for inst in result["layer"])
    # Each task's own NMS (as with separate branches) keeps other anchors for layer.
    own = Predictor(model, imgsz=IMGSZ, conf=0.25, shared_shapes=False).predict(images)
    assert any((inst.box, inst.mask.tobytes()) not in {(s.box, s.mask.tobytes()) for s in result["state"]}
               for result in own for inst in result["layer"])


@pytest.mark.slow
def test_a_shared_branch_learns_state_and_layer_apart_on_the_same_shapes():
    """Four drawn scenes, two garments each: state classes vary by scene, layer is top on
    the left and occluded on the right. The one instance head must find both garments and
    each class output must say its own task's class for it."""
    from model.net.box_ops import pairwise_iou
    from model.predictor import Predictor
    from tests.model.test_overfit import IMGSZ as SIZE
    from tests.model.test_overfit import draw_scene, mask_box, recalibrate_batchnorm, training_batch

    torch.manual_seed(0)
    scenes = [draw_scene(seed) for seed in range(4)]
    for _, labels in scenes:
        del labels["parts"]
    batch = training_batch(scenes)
    for task in batch["tasks"].values():  # each scene's garments are annotations 0 and 1
        task["ann_id"] = torch.tensor([k for _, labels in scenes for k in range(len(labels["state"]))])
        task["piece"] = torch.zeros_like(task["ann_id"])
    model = build_model([STATE, LAYER], "n", "yolov8", shared_geometry=[["state", "layer"]])
    loss_fn = MultiTaskLoss(model)
    optimiser = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)
    model.train()
    for _ in range(40):
        total, _ = loss_fn(model(batch["images"]), batch)
        optimiser.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        optimiser.step()

    recalibrate_batchnorm(model, batch["images"])
    predictions = Predictor(model, imgsz=SIZE, conf=0.25).predict([image for image, _ in scenes])
    for (_, labels), per_task in zip(scenes, predictions, strict=True):
        for task in ("state", "layer"):
            found = per_task[task]
            assert found, f"{task}: nothing predicted"
            iou = pairwise_iou(torch.tensor([mask_box(m) for m, _ in labels[task]]),
                               torch.tensor([p.box for p in found]))
            for g, (mask, class_id) in enumerate(labels[task]):
                best = int(iou[g].argmax())
                assert iou[g, best] > 0.5, f"{task} garment {g}: best box IoU {iou[g, best]:.2f}"
                assert found[best].class_id == class_id, \
                    f"{task} garment {g}: {found[best].class_name}, not class {class_id}"
                mask_iou = (found[best].mask & mask).sum() / (found[best].mask | mask).sum()
                assert mask_iou > 0.5, f"{task} garment {g}: mask IoU {mask_iou:.2f}"


def test_an_onnx_export_of_a_shared_model_keeps_one_shape_per_garment(tmp_path):
    import numpy as np

    from model.onnx_export import export_onnx
    from model.predictor import Predictor

    model = shared_model().eval()
    with torch.no_grad():
        for task in ("state", "layer"):
            for level in model.tasks["state+layer"].head.cls[task]:
                level[-1].bias.fill_(2.0)
    save_checkpoint(model, tmp_path / "shared", {"imgsz": IMGSZ})
    export_onnx(model, json.loads((tmp_path / "shared.json").read_text()), tmp_path / "shared.onnx")
    predictor = Predictor(str(tmp_path / "shared.onnx"), conf=0.25)
    assert predictor.follows == {"layer": "state"}
    image = np.random.default_rng(5).integers(0, 255, (IMGSZ, IMGSZ, 3), dtype=np.uint8)
    (result,) = predictor.predict([image])
    shapes = {(inst.box, inst.mask.tobytes()) for inst in result["state"]}
    assert result["layer"] and all((inst.box, inst.mask.tobytes()) in shapes for inst in result["layer"])


def test_review_proposals_keep_one_shape_per_garment_where_the_lead_is_unsure():
    """predict_for_review selects under ``conf`` (to count the near misses); a layer
    detection at an anchor whose state detection is under ``conf`` is a near miss too, so
    no layer proposal stands where no state proposal does."""
    import numpy as np

    from model.predictor import Predictor

    model = shared_model().eval()
    with torch.no_grad():  # state straddles conf; layer is sure everywhere
        for task, bias in (("state", 0.0), ("layer", 3.0)):
            for level in model.tasks["state+layer"].head.cls[task]:
                level[-1].bias.fill_(bias)
    images = [np.random.default_rng(k).integers(0, 255, (IMGSZ, IMGSZ, 3), dtype=np.uint8)
              for k in range(2)]
    reviews = Predictor(model, imgsz=IMGSZ, conf=0.5).predict_for_review(images)
    assert any(r.low_confidence["state"] for r in reviews)  # the case this test is about
    for review in reviews:
        result = review.instances
        shapes = {(inst.box, inst.mask.tobytes()) for inst in result["state"]}
        assert all((inst.box, inst.mask.tobytes()) in shapes for inst in result["layer"])
        assert len(result["layer"]) <= len(result["state"])
        assert review.low_confidence["layer"] >= review.low_confidence["state"]
