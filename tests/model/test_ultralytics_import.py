"""The restricted unpickler: imports an official-looking checkpoint, refuses a malicious one.

The "official" checkpoint is built here: our own layers, re-classed as the ultralytics
classes they stand for (in fake ``ultralytics.*`` modules that exist only while saving),
arranged as YOLOv8-seg's ``model.0`` .. ``model.22`` and saved in half precision with
``torch.save``, as ultralytics does. Loading must work with no ultralytics anywhere.
"""

import builtins
import copy
import os
import pickle
import sys
import types

import numpy as np
import pytest
import torch
from torch import nn

from common.errors import TeelabError
from model.net.blocks import DFL, SPPF, Bottleneck, C2f, Conv, Proto
from model.net.build import build_single_task
from model.net.tasks import TaskSpec
from model.ultralytics_import import load_ultralytics, read_ultralytics

COCO = TaskSpec("coco", "segment", tuple(f"thing{i}" for i in range(80)))
OFFICIAL_CLASSES = {
    Conv: "ultralytics.nn.modules.conv", C2f: "ultralytics.nn.modules.block",
    Bottleneck: "ultralytics.nn.modules.block", SPPF: "ultralytics.nn.modules.block",
    Proto: "ultralytics.nn.modules.block", DFL: "ultralytics.nn.modules.block",
}


def _fake_modules(monkeypatch) -> dict[str, type]:
    """Installs empty ``ultralytics.*`` modules holding look-alike classes, for pickling."""
    classes = {}
    for name in ("ultralytics", "ultralytics.nn", "ultralytics.nn.modules",
                 "ultralytics.nn.modules.conv", "ultralytics.nn.modules.block",
                 "ultralytics.nn.modules.head", "ultralytics.nn.tasks"):
        monkeypatch.setitem(sys.modules, name, types.ModuleType(name))
    homes = {ours.__name__: home for ours, home in OFFICIAL_CLASSES.items()}
    homes |= {"Concat": "ultralytics.nn.modules.conv", "Segment": "ultralytics.nn.modules.head",
              "SegmentationModel": "ultralytics.nn.tasks"}
    for name, home in homes.items():
        cls = type(name, (nn.Module,), {"__module__": home, "__qualname__": name})
        setattr(sys.modules[home], name, cls)
        classes[name] = cls
    return classes


def _official_looking(model, classes) -> nn.Module:
    """YOLOv8-seg's module tree (layer order written out here, independently)."""
    backbone, branch = model.backbone, model.tasks["coco"]
    neck, head = branch.neck, branch.head
    for module in model.modules():
        if type(module) in OFFICIAL_CLASSES:
            module.__class__ = classes[type(module).__name__]

    def concat():
        return classes["Concat"]()

    segment = classes["Segment"]()
    segment.cv2, segment.cv3, segment.cv4 = head.box, head.cls, head.coef
    segment.proto, segment.dfl = head.proto, head.dfl
    segment.nc, segment.stride = 80, torch.tensor([8.0, 16.0, 32.0])
    layers = [backbone.stem, backbone.down_p2, backbone.stage_p2, backbone.down_p3,
              backbone.stage_p3, backbone.down_p4, backbone.stage_p4, backbone.down_p5,
              backbone.stage_p5, backbone.sppf, nn.Upsample(scale_factor=2), concat(),
              neck.top_down_p4, nn.Upsample(scale_factor=2), concat(), neck.top_down_p3,
              neck.down_p3, concat(), neck.bottom_up_p4, neck.down_p4, concat(),
              neck.bottom_up_p5, segment]
    root = classes["SegmentationModel"]()
    root.model = nn.Sequential(*layers)
    root.names = dict(enumerate(COCO.classes))
    root.yaml = {"nc": 80, "scale": "n"}
    return root.half()


@pytest.fixture(scope="module")
def reference():
    torch.manual_seed(5)
    model = build_single_task(COCO, "n", "yolov8")
    with torch.no_grad():
        for name, tensor in model.state_dict().items():
            if "running_var" in name:
                tensor.uniform_(0.5, 2.0)
    return model.eval()


@pytest.fixture
def official_file(reference, tmp_path, monkeypatch):
    path = tmp_path / "yolov8n-seg.pt"
    with monkeypatch.context() as patch:  # the fake ultralytics exists only while saving
        root = _official_looking(copy.deepcopy(reference), _fake_modules(patch))
        _save_like_ultralytics(root, path)
    return path


def _save_like_ultralytics(root, path):
    torch.save({"date": "2024-01-01T00:00:00", "version": "8.1.0", "model": root, "ema": None,
                "optimizer": None, "epoch": -1, "train_args": {"imgsz": 640, "task": "segment"},
                "train_metrics": {"metrics/mAP50(M)": np.float64(0.5)}}, path)


def test_official_checkpoint_maps_onto_backbone_neck_and_head(reference, official_file):
    assert not [name for name in sys.modules if name.startswith("ultralytics")]
    weights = read_ultralytics(official_file)
    assert weights.task_type == "segment" and weights.scale == "n"
    assert weights.names[3] == "thing3" and len(weights.names) == 80
    assert "model.22.cv4.2.2.bias" in weights.state and "model.9.cv2.bn.running_var" in weights.state
    loaded = load_ultralytics(official_file)
    assert list(loaded.specs) == ["coco"] and loaded.specs["coco"].classes == COCO.classes
    expected, found = reference.state_dict(), loaded.state_dict()
    assert expected.keys() == found.keys()
    for key, value in expected.items():
        wanted = value.half().to(value.dtype) if value.is_floating_point() else value
        assert torch.equal(found[key], wanted), key
    images = torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        a = reference.half().float()(images)["coco"]
        b = loaded(images)["coco"]
    assert torch.allclose(a["mask_coef"], b["mask_coef"], atol=1e-5)


def test_official_weights_seed_every_task_of_a_new_model(official_file):
    specs = [TaskSpec("state", "segment", ("a", "b")), TaskSpec("points", "pose", ("p",), (2, 3))]
    model = load_ultralytics(official_file, specs=specs, head="hyctas")
    official = read_ultralytics(official_file).state
    for task in ("state", "points"):
        ours = model.tasks[task]
        assert torch.equal(ours.neck.bottom_up_p5.m[0].cv2.conv.weight,
                           official["model.21.m.0.cv2.conv.weight"].float())
        assert torch.equal(ours.head.box[1][0].conv.weight, official["model.22.cv2.1.0.conv.weight"].float())
    assert torch.equal(model.backbone.sppf.cv1.bn.weight, official["model.9.cv1.bn.weight"].float())
    assert torch.equal(model.tasks["state"].head.proto.upsample.weight,
                       official["model.22.proto.upsample.weight"].float())


class _RunsACommand:
    def __init__(self, call, argument):
        self.call, self.argument = call, argument

    def __reduce__(self):
        return self.call, (self.argument,)


@pytest.mark.parametrize("call", ["system", "eval"])
def test_a_malicious_checkpoint_is_refused_and_runs_nothing(tmp_path, call):
    marker = tmp_path / "ran"
    command = f"touch {marker}"
    payload = (_RunsACommand(os.system, command) if call == "system" else
               _RunsACommand(builtins.eval, f"__import__('os').system({command!r})"))
    path = tmp_path / "evil.pt"
    torch.save({"model": payload, "ema": None}, path)
    with pytest.raises(TeelabError, match=rf"refused to load: .*(posix|os|builtins)\.{call}\b"):
        load_ultralytics(path)
    assert not marker.exists()


def test_a_plain_pickle_is_not_even_opened(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "evil.pt"
    path.write_bytes(pickle.dumps(_RunsACommand(os.system, f"touch {marker}")))
    with pytest.raises(TeelabError, match="not a zip-format torch checkpoint"):
        load_ultralytics(path)
    assert not marker.exists()


def test_compose_command_seeds_schema_tasks_from_an_official_file(official_file, tmp_path, capsys):
    from app.cli import main
    from model.checkpoint import load_checkpoint

    code = main(["compose", "--from", str(official_file), "--backbone-from", str(official_file),
                 "--tasks", "state,layer", "--head", "yolov8", "--out", str(tmp_path / "seed")])
    assert code == 0, capsys.readouterr().err
    model, meta = load_checkpoint(tmp_path / "seed")
    assert list(model.specs) == ["state", "layer"] and meta["parent"] == str(official_file)
    official = read_ultralytics(official_file).state
    assert torch.equal(model.tasks["layer"].neck.top_down_p4.cv2.bn.running_mean,
                       official["model.12.cv2.bn.running_mean"].float())
