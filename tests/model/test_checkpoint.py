"""safetensors + JSON checkpoints: exact round trips, and mismatches named."""

import json

import pytest
import torch

from common.errors import TeelabError
from model.checkpoint import load_checkpoint, load_weights, read_meta, save_checkpoint
from model.net.build import build_model
from model.net.tasks import TaskSpec
from model.predictor import Predictor
from model.ship import main as ship_main

STATE = TaskSpec("state", "segment", ("flat", "strip", "stack"))
POINTS = TaskSpec("points", "pose", ("hand",), kpt_shape=(2, 3))


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(1)
    built = build_model([STATE, POINTS], "n", "hyctas")
    with torch.no_grad():  # make BN statistics and gamma non-default, so they must travel
        for name, tensor in built.state_dict().items():
            if tensor.is_floating_point() and ("running" in name or "gamma" in name):
                tensor.uniform_(0.5, 1.5)
    return built.eval()


def test_round_trip_is_exact(model, tmp_path):
    weights, meta_path = save_checkpoint(model, tmp_path / "m", {"imgsz": 320, "parent": "p0",
                                                                 "metrics": {"map": 0.5}})
    assert weights.name == "m.safetensors" and meta_path.name == "m.json"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json", "m.safetensors"]
    loaded, meta = load_checkpoint(tmp_path / "m")
    ours, theirs = model.state_dict(), loaded.state_dict()
    assert ours.keys() == theirs.keys()
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)
    assert meta["tasks"][1]["kpt_shape"] == [2, 3] and meta["scale"] == "n"
    assert (meta["head"], meta["imgsz"], meta["parent"]) == ("hyctas", 320, "p0")
    assert set(meta) >= {"tasks", "scale", "head", "imgsz", "parts_convention", "data",
                         "metrics", "parent", "created"}
    images = torch.rand(1, 3, 64, 64)
    with torch.inference_mode():
        a, b = model(images), loaded(images)
    assert torch.equal(a["state"]["proto"], b["state"]["proto"])
    assert torch.equal(a["points"]["kpts"], b["points"]["kpts"])


def test_float16_shipping_copy_loads_back_as_float32(model, tmp_path):
    save_checkpoint(model, tmp_path / "ship", half=True)
    loaded, meta = load_checkpoint(tmp_path / "ship.safetensors")
    assert meta["dtype"] == "float16"
    weight = loaded.backbone.stem.conv.weight
    assert weight.dtype == torch.float32
    assert torch.equal(weight, model.backbone.stem.conv.weight.half().float())


def test_expected_tasks_that_differ_are_named(model, tmp_path):
    save_checkpoint(model, tmp_path / "m")
    other = TaskSpec("state", "segment", ("flat", "strip"))
    with pytest.raises(TeelabError, match=r"no task parts; task state classes is"):
        load_checkpoint(tmp_path / "m", tasks=[other, POINTS,
                                               TaskSpec("parts", "segment", ("a",))])


def test_weights_that_do_not_fit_are_named(model, tmp_path):
    save_checkpoint(model, tmp_path / "m")
    smaller = build_model([TaskSpec("state", "segment", ("flat",)), POINTS], "n", "hyctas")
    with pytest.raises(TeelabError, match=r"shape mismatch: tasks\.state\.head\.cls\.0\.2\.weight"):
        load_weights(smaller, tmp_path / "m")
    meta = json.loads((tmp_path / "m.json").read_text())
    meta["tasks"][0]["classes"] = ["flat"]
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(TeelabError, match="does not fit the model"):
        load_checkpoint(tmp_path / "m")


def test_missing_and_broken_checkpoints_are_clear_errors(tmp_path):
    with pytest.raises(TeelabError, match="not found"):
        load_checkpoint(tmp_path / "none")
    (tmp_path / "bad.json").write_text('{"tasks": []}')
    (tmp_path / "bad.safetensors").write_bytes(b"junk")
    with pytest.raises(TeelabError, match="missing scale, head"):
        load_checkpoint(tmp_path / "bad")


def test_a_chosen_inference_size_is_the_predictors_default_and_ships(model, tmp_path):
    save_checkpoint(model, tmp_path / "trained", {"imgsz": 64})
    assert Predictor(tmp_path / "trained").imgsz == 64  # none chosen: the training size
    assert ship_main([str(tmp_path / "trained"), str(tmp_path / "ship"), "--predict-imgsz", "96"]) == 0
    assert (read_meta(tmp_path / "ship")["imgsz"], read_meta(tmp_path / "ship")["predict_imgsz"]) == (64, 96)
    assert Predictor(tmp_path / "ship").imgsz == 96
    assert Predictor(tmp_path / "ship", imgsz=128).imgsz == 128  # asked for: what was asked
    assert ship_main([str(tmp_path / "ship"), str(tmp_path / "again")]) == 0
    assert read_meta(tmp_path / "again")["predict_imgsz"] == 96  # a copy of a copy keeps it


def test_shipping_a_bad_inference_size_is_refused_before_anything_is_written(model, tmp_path, capsys):
    save_checkpoint(model, tmp_path / "trained", {"imgsz": 64})
    assert ship_main([str(tmp_path / "trained"), str(tmp_path / "ship")]) == 0
    before = (tmp_path / "ship.json").read_bytes()
    with pytest.raises(SystemExit) as stop:
        ship_main([str(tmp_path / "trained"), str(tmp_path / "ship"), "--predict-imgsz", "100"])
    assert stop.value.code == 2 and "predict_imgsz 100 is not a multiple of 32" in capsys.readouterr().err
    assert (tmp_path / "ship.json").read_bytes() == before  # the good copy is kept


@pytest.mark.parametrize("size", [100, 0, "384", 16384, True])
def test_a_bad_inference_size_is_refused_when_read(model, tmp_path, size):
    save_checkpoint(model, tmp_path / "m", {"imgsz": 64, "predict_imgsz": size})
    with pytest.raises(TeelabError, match="predict_imgsz .* is not a multiple of 32"):
        read_meta(tmp_path / "m")


def test_a_chosen_nms_iou_is_the_predictors_default_ships_and_is_checked(model, tmp_path, capsys):
    save_checkpoint(model, tmp_path / "trained", {"imgsz": 64})
    assert Predictor(tmp_path / "trained").iou == 0.7  # none chosen
    assert ship_main([str(tmp_path / "trained"), str(tmp_path / "ship"), "--predict-iou", "0.5"]) == 0
    assert read_meta(tmp_path / "ship")["predict_iou"] == 0.5
    assert Predictor(tmp_path / "ship").iou == 0.5
    assert Predictor(tmp_path / "ship", iou=0.6).iou == 0.6  # asked for: what was asked
    assert ship_main([str(tmp_path / "ship"), str(tmp_path / "again")]) == 0
    assert read_meta(tmp_path / "again")["predict_iou"] == 0.5  # a copy of a copy keeps it
    with pytest.raises(SystemExit) as stop:
        ship_main([str(tmp_path / "trained"), str(tmp_path / "bad"), "--predict-iou", "1.5"])
    assert stop.value.code == 2 and "predict_iou 1.5 is not a number in (0, 1]" in capsys.readouterr().err
    assert not (tmp_path / "bad.json").exists()
    for bad in (0, "0.5", 2.0, True):
        save_checkpoint(model, tmp_path / "m", {"imgsz": 64, "predict_iou": bad})
        with pytest.raises(TeelabError, match="predict_iou: predict_iou .* is not a number"):
            read_meta(tmp_path / "m")


def test_the_flip_setting_ships_is_the_predictors_default_and_is_checked(model, tmp_path, capsys):
    save_checkpoint(model, tmp_path / "trained", {"imgsz": 64})
    assert Predictor(tmp_path / "trained").flip is False  # none chosen
    assert ship_main([str(tmp_path / "trained"), str(tmp_path / "ship"), "--predict-flip"]) == 0
    assert read_meta(tmp_path / "ship")["predict_flip"] is True
    assert Predictor(tmp_path / "ship").flip is True
    assert Predictor(tmp_path / "ship", flip=False).flip is False  # asked for: what was asked
    assert ship_main([str(tmp_path / "ship"), str(tmp_path / "again")]) == 0
    assert read_meta(tmp_path / "again")["predict_flip"] is True  # a copy of a copy keeps it
    assert ship_main([str(tmp_path / "ship"), str(tmp_path / "off"), "--no-predict-flip"]) == 0
    assert "predict_flip" not in read_meta(tmp_path / "off")
    for bad in ("yes", 1, 0.0):
        save_checkpoint(model, tmp_path / "m", {"imgsz": 64, "predict_flip": bad})
        with pytest.raises(TeelabError, match="predict_flip .* is not true or false"):
            read_meta(tmp_path / "m")


def test_a_fine_tuned_model_keeps_the_settings_chosen_for_its_parent():
    from model.checkpoint import carried_inference_settings

    parent = {"imgsz": 320, "predict_imgsz": 384, "predict_iou": 0.5, "parts_crops_imgsz": 320}
    assert carried_inference_settings(parent, 320) == {
        "predict_imgsz": 384, "predict_iou": 0.5, "parts_crops_imgsz": 320}
    # The flip carries at any size, as the IoU does.
    assert carried_inference_settings({**parent, "predict_flip": True}, 256) == {"predict_iou": 0.5, "predict_flip": True}
    # At another size only the NMS IoU carries; without crops in training, no crops.
    assert carried_inference_settings(parent, 256) == {"predict_iou": 0.5}
    assert carried_inference_settings(parent, 320, parts_crops=False) == {
        "predict_imgsz": 384, "predict_iou": 0.5}
    assert carried_inference_settings({"imgsz": 320}, 320) == {}
