"""The state head on crops: its reading becomes the garment's state, it travels with the
checkpoint, a tampered JSON entry fails in one line, and the fit learns."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from common.errors import TeelabError
from model.checkpoint import load_checkpoint, read_meta, save_checkpoint
from model.mask_crops import MaskCrop
from model.net.build import build_model
from model.net.state_crops import CropStateHead
from model.net.tasks import TaskSpec
from model.predictor import Instance, Predictor
from model.state_crops import (
    ALTERNATIVE_SHARE,
    SHAPE_FEATURES,
    feature_count,
    relabel,
    shape_features,
)
from model.train.state_crops import accuracy, fit_head
from model.train.state_crops import main as fit_main

STATES = ("flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table")
GARMENT_STATES = STATES[:-1]
SHIPPED = "static/models/teelab-tshirt-n"
DEMO_PHOTO = "static/demo/images/0373fc11-3fca-4b92-8ae5-e208d53135a0.jpg"


def _garment(score: float = 0.8, name: str = "flat") -> Instance:
    window = np.ones((10, 20), bool)
    return Instance(class_id=STATES.index(name), class_name=name, score=score, box=(5.0, 5.0, 25.0, 15.0),
                    crop=MaskCrop(window, 5, 5, (40, 40)), margin=0.5)


def test_the_heads_reading_becomes_the_state_and_the_score_stays():
    garment = _garment()
    reading = np.array([0.05, 0.0, 0.3, 0.6, 0.05, 0.0])
    alternatives = relabel(garment, reading, GARMENT_STATES, STATES, conf=0.001)
    assert (garment.class_name, garment.class_id, garment.score) == ("fold-4", 3, 0.8)
    assert garment.margin == pytest.approx(0.8 * (0.6 - 0.3))
    # The other likely states, each at a quarter of its probability times the score.
    assert [(a.class_name, round(a.score, 4)) for a in alternatives] == [
        ("fold-2", round(0.8 * 0.3 * ALTERNATIVE_SHARE, 4)), ("flat", round(0.8 * 0.05 * ALTERNATIVE_SHARE, 4)),
        ("fold-s", round(0.8 * 0.05 * ALTERNATIVE_SHARE, 4))]
    assert all(a.box == garment.box and np.array_equal(a.mask, garment.mask) for a in alternatives)


def test_alternatives_under_the_display_threshold_are_not_proposed():
    garment = _garment(score=0.9)
    alternatives = relabel(garment, np.array([0.45, 0.0, 0.55, 0.0, 0.0, 0.0]), GARMENT_STATES, STATES, conf=0.25)
    assert garment.class_name == "fold-2" and alternatives == []


def test_states_the_task_lacks_are_never_given():
    garment = _garment()
    relabel(garment, np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.9]), GARMENT_STATES, ("flat", "fold-2"), conf=0.25)
    assert garment.class_name == "flat"


def test_the_window_of_a_mask_crop_is_that_window_of_the_full_mask():
    rng = np.random.default_rng(0)
    crop = MaskCrop(rng.random((12, 9)) > 0.5, 4, 7, (30, 30))
    for window in ((0, 0, 30, 30), (10, 8, 14, 20), (0, 0, 8, 5), (20, 20, 30, 30)):
        x0, y0, x1, y1 = window
        assert np.array_equal(crop.within(*window), crop.full()[y0:y1, x0:x1])


def test_shape_features_tell_a_band_from_a_square():
    band = shape_features(np.ones((10, 40), bool), (0.0, 0.0, 40.0, 10.0), (100, 100))
    square = shape_features(np.pad(np.ones((10, 10), bool), 5), (5.0, 5.0, 15.0, 15.0), (100, 100))
    assert band.shape == square.shape == (SHAPE_FEATURES,)
    assert band[-3] == pytest.approx(np.log(4.0)) and square[-3] == pytest.approx(0.0)
    assert band[-1] == pytest.approx(1.0) and square[-1] == pytest.approx(1.0)
    assert band[:-3].min() == 1.0 and square[:-3].min() == 0.0  # the square's margin shows


def _rigged_head(model, say: str) -> CropStateHead:
    """A head that reads every crop as ``say``."""
    head = CropStateHead(in_features=feature_count(model.backbone.out_channels), classes=GARMENT_STATES,
                         hidden=4)
    with torch.no_grad():
        for layer in head.layers:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.zero_()
                layer.bias.zero_()
        head.layers[-1].bias[GARMENT_STATES.index(say)] = 10.0
    return head.eval()


def test_the_predictor_restates_each_found_shirt_from_its_crop_unless_told_not_to():
    model, _ = load_checkpoint(SHIPPED)
    model.state_crops = _rigged_head(model, "stack")
    photo = cv2.imread(DEMO_PHOTO)
    whole = Predictor(model, imgsz=384, state_crops=False).predict(photo, tasks=["state"])[0]["state"]
    restated = Predictor(model, imgsz=384).predict(photo, tasks=["state"])[0]["state"]
    shirts = [g for g in whole if g.class_name != "table" and g.score >= 0.25]
    assert shirts and all(g.class_name != "stack" for g in shirts)
    found = [g for g in restated if g.score >= 0.25 and g.class_name != "table"]
    assert found and {g.class_name for g in found} == {"stack"}
    assert max(g.score for g in found) == pytest.approx(max(g.score for g in shirts))


def test_asking_for_the_head_where_there_is_none_is_one_clear_error():
    model, _ = load_checkpoint(SHIPPED)
    model.state_crops = None
    with pytest.raises(TeelabError, match="no state head on crops"):
        Predictor(model, state_crops=True)


def test_the_head_travels_with_the_checkpoint(tmp_path):
    model = build_model([TaskSpec("state", "segment", STATES)], scale="n")
    model.state_crops = _rigged_head(model, "fold-s")
    save_checkpoint(model, tmp_path / "ck", {"imgsz": 64})
    meta = json.loads((tmp_path / "ck.json").read_text())
    assert meta["state_crops"] == {"in_features": model.state_crops.in_features, "classes": list(GARMENT_STATES),
                                   "hidden": 4, "imgsz": 320}
    loaded, _ = load_checkpoint(tmp_path / "ck")
    assert loaded.state_crops is not None
    for name, value in model.state_crops.state_dict().items():
        assert torch.equal(loaded.state_crops.state_dict()[name], value)
    # Without the head, the JSON says nothing of one.
    model.state_crops = None
    save_checkpoint(model, tmp_path / "plain", {"imgsz": 64, "state_crops": meta["state_crops"]})
    assert "state_crops" not in json.loads((tmp_path / "plain.json").read_text())


@pytest.mark.parametrize("bad", [{"in_features": "2000", "classes": ["a", "b"]},
                                 {"in_features": 10, "classes": "flat"},
                                 {"in_features": 10, "classes": ["a", "b"], "imgsz": 100},
                                 {"in_features": 60000, "hidden": 4000, "classes": ["a", "b"]},
                                 [1, 2]])
def test_a_tampered_head_entry_fails_in_one_line(tmp_path, bad):
    model = build_model([TaskSpec("state", "segment", STATES)], scale="n")
    save_checkpoint(model, tmp_path / "ck", {"imgsz": 64})
    meta = json.loads((tmp_path / "ck.json").read_text())
    (tmp_path / "ck.json").write_text(json.dumps({**meta, "state_crops": bad}))
    with pytest.raises(TeelabError, match="state_crops") as caught:
        read_meta(tmp_path / "ck")
    assert "\n" not in str(caught.value)


def test_the_fit_learns_features_that_tell_the_states_apart():
    rng = np.random.default_rng(1)
    labels = torch.from_numpy(rng.integers(0, 6, 600))
    features = torch.from_numpy(rng.normal(0, 1, (600, 20)).astype(np.float32))
    features[torch.arange(600), labels] += 5.0  # class k lifts feature k
    head = fit_head(features[:400], labels[:400], GARMENT_STATES, hidden=16, epochs=60, imgsz=320, seed=0)
    assert accuracy(head, features[400:], labels[400:])["all"] > 0.9
    shuffled = fit_head(features[:400], labels[torch.randperm(400)], GARMENT_STATES, hidden=16, epochs=60,
                        imgsz=320, seed=0)
    assert accuracy(shuffled, features[400:], labels[400:])["all"] < 0.5


def test_the_fit_command_writes_a_checkpoint_that_predicts_with_its_head(tmp_path, capsys):
    from app.cli import main as teelab

    assert teelab(["synth", str(tmp_path / "scenes"), "--n", "16", "--seed", "3", "--imgsz", "160"]) == 0
    assert fit_main(["--data", str(tmp_path / "scenes"), "--weights", SHIPPED, "--out", str(tmp_path / "ck"),
                     "--epochs", "5", "--hidden", "8"]) == 0
    assert "val accuracy" in capsys.readouterr().out
    meta = read_meta(tmp_path / "ck")
    assert meta["state_crops"]["classes"] == list(GARMENT_STATES)
    assert meta["state_crops_fit"]["train_crops"] > 10 and meta["predict_flip"] is True
    assert meta["dtype"] == "float16"
    predictor = Predictor(tmp_path / "ck")
    assert predictor.state_head is not None
    # A fine-tune that trains the backbone carries the head as it came (it is fitted only here).
    from model.train.loop import TrainConfig, train
    result = train(TrainConfig(data=tmp_path / "scenes", weights=tmp_path / "ck", out=tmp_path / "tuned",
                               imgsz=160, epochs=1, max_steps=2, batch=2, optimizer="sgd", lr=0.01,
                               workers=0, threads=1, val_images=0, parts_crops=False))
    tuned, _ = load_checkpoint(result.last)
    before, _ = load_checkpoint(tmp_path / "ck")
    assert not torch.equal(tuned.backbone.stem.conv.weight, before.backbone.stem.conv.weight)
    for name, value in before.state_crops.state_dict().items():
        assert torch.equal(tuned.state_crops.state_dict()[name], value), name
    for flag, used in (([], True), (["--no-state-crops"], False)):
        out = tmp_path / f"pred-{used}"
        assert teelab(["predict", str(tmp_path / "scenes" / "images"), "--weights", str(tmp_path / "ck"),
                       "--out", str(out), "--tasks", "state", *flag]) == 0
        assert json.loads((out / "state.json").read_text())["info"]["state_crops"] is used
    from model.ship import ship
    ship(tmp_path / "ck", tmp_path / "shipped")
    assert read_meta(tmp_path / "shipped")["state_crops"] == meta["state_crops"]


def test_the_fit_command_refuses_a_folder_without_states(tmp_path):
    (tmp_path / "empty" / "images").mkdir(parents=True)
    with pytest.raises(SystemExit) as caught:
        fit_main(["--data", str(tmp_path / "empty"), "--weights", SHIPPED, "--out", str(tmp_path / "ck")])
    assert caught.value.code == 2


def test_a_head_that_does_not_fit_the_backbone_fails_in_one_line(tmp_path):
    model = build_model([TaskSpec("state", "segment", STATES)], scale="n")
    model.state_crops = _rigged_head(model, "flat")
    save_checkpoint(model, tmp_path / "ck", {"imgsz": 64})
    meta = json.loads((tmp_path / "ck.json").read_text())
    wrong = {**meta["state_crops"], "in_features": meta["state_crops"]["in_features"] - 1}
    (tmp_path / "ck.json").write_text(json.dumps({**meta, "state_crops": wrong}))
    with pytest.raises(TeelabError, match="state_crops reads 2178 features; a scale n backbone gives 2179"):
        load_checkpoint(tmp_path / "ck")
