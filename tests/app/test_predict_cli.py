"""``teelab predict`` and ``teelab eval --weights`` on a briefly trained checkpoint."""

from __future__ import annotations

import json

import pytest
import torch

from common.files import read_json
from model.data import dataset_folder as df
from model.eval.evaluate import evaluate_model
from model.predictor import Predictor
from model.train.loop import TrainConfig, train
from tests.app.test_model_commands import teelab_here
from tests.dataset_factory import make_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    data = tmp_path_factory.mktemp("data")
    make_dataset(data, n=6, seed=5, splits=["train", "val"])
    out = tmp_path_factory.mktemp("run")
    train(TrainConfig(data=data, out=out, imgsz=64, epochs=1, batch=3, workers=0, threads=1,
                      parts_crops=False, val_images=None, augment="off"))
    return data, out / "best"


def test_predictions_score_as_eval_weights_does(trained, tmp_path, capsys):
    data, weights = trained
    pred = tmp_path / "pred"
    code, out, err = teelab_here(capsys, "predict", data / "images", "--weights", weights,
                                 "--out", pred, "--json")
    assert code == 0, err
    summary = json.loads(out)
    assert summary["images"] == 6 and set(summary["instances"]) == {"state", "layer", "parts"}
    doc = read_json(pred / "state.json")
    assert sorted(img["file_name"] for img in doc["images"]) == [f"img_{i:03d}.png" for i in range(6)]
    assert doc["annotations"] and all("score" in ann for ann in doc["annotations"])
    assert doc["info"]["conf"] == 0.001 and doc["info"]["fps"] > 0
    code, out, err = teelab_here(capsys, "eval", "--data", data, "--predictions", pred, "--json")
    assert code == 0, err
    from_folder = json.loads(out)
    code, out, err = teelab_here(capsys, "eval", "--data", data, "--weights", weights, "--json")
    assert code == 0, err
    from_weights = json.loads(out)
    assert from_folder["tasks"] == from_weights["tasks"]
    assert from_weights["fps"] > 0
    # Instance for instance, predict wrote what eval --weights scored.
    predictor = Predictor(weights, conf=0.001, max_det=100)
    scored = tmp_path / "scored"
    evaluate_model(predictor.predict, list(predictor.specs.values()), data, split="all", out=scored)
    for task in ("state", "layer", "parts"):
        assert by_file(read_json(pred / f"{task}.json")) == by_file(read_json(scored / f"{task}.json"))


def by_file(doc: dict) -> dict[str, list]:
    names = {img["id"]: img["file_name"] for img in doc["images"]}
    found: dict[str, list] = {name: [] for name in names.values()}
    for ann in doc["annotations"]:
        found[names[ann["image_id"]]].append((ann["category_id"], ann["bbox"], ann["score"],
                                              ann.get("segmentation")))
    return found


def test_predict_reads_a_dataset_folder_and_subfolders(trained, tmp_path, capsys):
    data, weights = trained
    pred = tmp_path / "pred"
    code, _, err = teelab_here(capsys, "predict", data, "--weights", weights, "--out", pred,
                               "--tasks", "parts")
    assert code == 0, err
    assert df.find_tasks(pred) == ["parts"]
    nested = tmp_path / "photos"
    (nested / "day1").mkdir(parents=True)
    (nested / "day1" / "a.png").write_bytes((data / "images" / "img_000.png").read_bytes())
    (nested / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not a jpeg")
    code, out, err = teelab_here(capsys, "predict", nested, "--weights", weights,
                                 "--out", tmp_path / "p2", "--json")
    assert code == 0, err
    assert json.loads(out)["images"] == 1
    assert "teelab: warning:" in err and "broken.jpg" in err
    names = [img["file_name"] for img in read_json(tmp_path / "p2" / "state.json")["images"]]
    assert names == ["day1/a.png"]


def _one_error_line(result, *fragments):
    code, _, err = result
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("teelab: error:"), err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def test_bad_input_is_one_line_and_exit_2(trained, tmp_path, capsys):
    data, weights = trained
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("mine")
    _one_error_line(teelab_here(capsys, "predict", data / "images", "--weights", weights,
                                "--out", full), "not empty", "--force")
    assert (full / "keep.txt").read_text() == "mine"
    _one_error_line(teelab_here(capsys, "predict", data / "images", "--weights", weights,
                                "--out", tmp_path / "p", "--tasks", "state,sleeves"),
                    "no task sleeves")
    _one_error_line(teelab_here(capsys, "eval", "--data", data, "--weights", weights,
                                "--tasks", "sleeves"), "no task sleeves", "state")
    _one_error_line(teelab_here(capsys, "predict", tmp_path / "nowhere", "--weights", weights,
                                "--out", tmp_path / "p"), "no such folder")
    _one_error_line(teelab_here(capsys, "predict", data / "images", "--weights", tmp_path / "x",
                                "--out", tmp_path / "p"), "not found")
    _one_error_line(teelab_here(capsys, "predict", data / "images", "--weights", weights,
                                "--out", tmp_path / "p", "--imgsz", "100"), "multiple of 32")
