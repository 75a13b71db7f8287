"""Composing single-task checkpoints, and adding a task without touching the others."""

import pytest
import torch

from common.errors import TeelabError
from model.checkpoint import load_checkpoint, save_checkpoint
from model.compose import add_task, compose, set_head
from model.net.build import build_model, build_single_task
from model.net.state_crops import CropStateHead
from model.net.tasks import TaskSpec
from model.state_crops import feature_count

STATE = TaskSpec("state", "segment", ("flat", "strip", "stack"))
PARTS = TaskSpec("parts", "segment", ("collar", "sleeve"))
BOXES = TaskSpec("boxes", "detect", ("shirt",))


def _randomise_bn(model):
    with torch.no_grad():
        for name, tensor in model.state_dict().items():
            if tensor.is_floating_point() and "running_var" in name:
                tensor.uniform_(0.5, 2.0)
    return model.eval()


@pytest.fixture(scope="module")
def singles(tmp_path_factory):
    """Two single-task checkpoints that share one backbone's weights, and a third that doesn't."""
    folder = tmp_path_factory.mktemp("singles")
    torch.manual_seed(3)
    state = _randomise_bn(build_single_task(STATE, "n", "yolov8"))
    parts = _randomise_bn(build_single_task(PARTS, "n", "yolov8"))
    parts.backbone.load_state_dict(state.backbone.state_dict())
    save_checkpoint(state, folder / "state")
    save_checkpoint(parts, folder / "parts")
    return folder, {"state": state, "parts": parts}


def test_composed_tasks_give_their_sources_outputs(singles):
    folder, models = singles
    composed = compose([folder / "state", folder / "parts"], backbone_from=folder / "state")
    assert list(composed.specs) == ["state", "parts"]
    images = torch.rand(2, 3, 96, 96)
    with torch.inference_mode():
        together = composed(images)
        for name, model in models.items():
            alone = model(images)[name]
            for key in ("boxes", "scores", "mask_coef", "proto"):
                assert torch.allclose(together[name][key], alone[key], atol=1e-5), (name, key)


def test_the_state_head_on_crops_comes_with_the_backbone_it_reads(singles, tmp_path):
    folder, models = singles
    state = models["state"]
    head = CropStateHead(in_features=feature_count(state.backbone.out_channels), classes=STATE.classes, hidden=4)
    torch.nn.init.normal_(head.layers[1].weight)
    state.state_crops = head
    try:
        save_checkpoint(state, tmp_path / "state_head")
    finally:
        state.state_crops = None
    composed = compose([tmp_path / "state_head", folder / "parts"], backbone_from=tmp_path / "state_head")
    assert composed.state_crops is not None
    for name, value in head.state_dict().items():
        assert torch.equal(composed.state_crops.state_dict()[name], value), name
    # A backbone taken from a model without one brings none.
    assert compose([tmp_path / "state_head", folder / "parts"], backbone_from=folder / "parts").state_crops is None


def test_compose_refuses_mixed_scales_and_repeated_tasks(singles, tmp_path):
    folder, _ = singles
    save_checkpoint(build_single_task(PARTS, "s", "yolov8"), tmp_path / "parts_s")
    with pytest.raises(TeelabError, match="scale s differs"):
        compose([folder / "state", tmp_path / "parts_s"], backbone_from=folder / "state")
    with pytest.raises(TeelabError, match="more than one source"):
        compose([folder / "state", folder / "state"], backbone_from=folder / "state")


def test_add_task_leaves_the_other_tasks_bit_identical(singles):
    folder, _ = singles
    model = compose([folder / "state", folder / "parts"], backbone_from=folder / "state")
    images = torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        before = model(images)
    before_weights = {k: v.clone() for k, v in model.state_dict().items()}
    add_task(model, TaskSpec("layer", "segment", ("top", "occluded")), init_from="state")
    add_task(model, BOXES)
    with torch.inference_mode():
        after = model(images)
    assert list(after) == ["state", "parts", "layer", "boxes"]
    for name in ("state", "parts"):
        for key, value in before[name].items():
            assert torch.equal(value, after[name][key]), (name, key)
    now = model.state_dict()
    assert all(torch.equal(v, now[k]) for k, v in before_weights.items())
    # "layer" was seeded from "state" wherever shapes agree; "boxes" started fresh.
    layer, state, boxes = (model.tasks[n] for n in ("layer", "state", "boxes"))
    assert torch.equal(layer.neck.top_down_p3.cv1.conv.weight, state.neck.top_down_p3.cv1.conv.weight)
    assert torch.equal(layer.head.proto.cv1.conv.weight, state.head.proto.cv1.conv.weight)
    assert not torch.equal(boxes.neck.top_down_p3.cv1.conv.weight,
                           state.neck.top_down_p3.cv1.conv.weight)


def test_add_task_refuses_a_name_it_has(singles):
    folder, _ = singles
    model = compose([folder / "state"], backbone_from=folder / "state")
    with pytest.raises(TeelabError, match="already has a task state"):
        add_task(model, STATE)


def test_set_head_keeps_the_neck_and_the_convolutions_and_saves_a_mixed_model(tmp_path):
    torch.manual_seed(5)
    model = build_model([STATE, PARTS], "n", "hyctas").eval()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    fresh = set_head(model, "parts", "yolov8")
    assert fresh == []  # a yolov8 head is a hyctas head without its attention block
    after = model.state_dict()
    dropped = [k for k in before if k not in after]
    assert dropped and all(k.startswith("tasks.parts.head.") for k in dropped)
    assert all(torch.equal(after[k], before[k]) for k in after)
    assert model.tasks["parts"].head.variant == "yolov8"
    assert model.tasks["state"].head.variant == "hyctas"
    assert set_head(model, "state", "hyctas") == []
    save_checkpoint(model, tmp_path / "mixed")
    loaded, meta = load_checkpoint(tmp_path / "mixed")
    assert meta["head"] == "mixed"
    assert {n: b.head.variant for n, b in loaded.tasks.items()} == {"state": "hyctas",
                                                                     "parts": "yolov8"}
    images = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        want, got = model(images), loaded.eval()(images)
    for task in ("state", "parts"):
        for name, tensor in want[task].items():
            assert torch.allclose(tensor, got[task][name], atol=1e-5), (task, name)
    with pytest.raises(TeelabError, match="no task"):
        set_head(model, "layer", "yolov8")
