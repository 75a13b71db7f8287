"""``teelab export-model``: the shipped model as ONNX, run by onnxruntime, gives torch's
outputs and torch's scores.

The shipped checkpoint is exported once (by the command, as a user types it) and compared
on the demo photos (real photos with hand-drawn masks): every raw output of every task,
then the mAP pycocotools gives the Predictor's detections from each.
"""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from model.checkpoint import load_checkpoint
from model.data.letterbox import letterbox
from model.eval.evaluate import evaluate_model
from model.net.fuse import inference_input, inference_model
from model.onnx_network import OnnxNetwork
from model.predictor import Predictor
from tests.app.test_model_commands import teelab_here
from tests.conftest import run_teelab

STATIC = Path(__file__).resolve().parents[2] / "static"
DEMO = STATIC / "demo"
SHIPPED = STATIC / "models" / "teelab-tshirt-n"
PHOTOS = 4  # the fixed set: the demo's first photos by name


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    """``teelab export-model teelab-tshirt-n --format onnx --out model.onnx`` in a folder
    holding a copy of the shipped checkpoint."""
    folder = tmp_path_factory.mktemp("export")
    for suffix in (".json", ".safetensors"):
        shutil.copy(SHIPPED.with_suffix(suffix), folder)
    result = run_teelab("export-model", "teelab-tshirt-n", "--format", "onnx", "--out",
                        "model.onnx", cwd=folder)
    assert result.returncode == 0, result.stderr
    assert "model.onnx" in result.stdout and "batch dynamic" in result.stdout
    return folder / "model.onnx"


def _demo_batch(count: int, imgsz: int) -> torch.Tensor:
    paths = sorted((DEMO / "images").iterdir())[:count]
    return torch.from_numpy(np.stack([letterbox(cv2.imread(str(p)), imgsz)[0] for p in paths]))


@pytest.mark.slow
def test_onnxruntime_outputs_equal_torch_within_1e_4(exported):
    meta = json.loads(exported.with_suffix(".json").read_text())
    model, _ = load_checkpoint(SHIPPED)
    assert meta["tasks"] == json.loads(SHIPPED.with_suffix(".json").read_text())["tasks"]
    assert [o["name"] for o in meta["onnx"]["outputs"]] == [
        f"{task}.{key}" for task in model.specs for key in ("boxes", "scores", "mask_coef", "proto")]
    network = OnnxNetwork(exported)
    imgsz = meta["imgsz"]
    # Three images: the batch is dynamic (the export traced two).
    images = _demo_batch(3, imgsz)
    with torch.inference_mode():
        expected = model.eval()(images)
        folded = inference_model(model, torch.device("cpu"))(inference_input(images, torch.device("cpu")))
    got = network(images)
    assert got.keys() == expected.keys() == set(model.specs)
    for task, values in expected.items():
        assert got[task].keys() == values.keys()
        for key, value in values.items():
            assert got[task][key].shape == value.shape, (task, key)
            # Boxes are input pixels: compared as fractions of the input, as in test_fuse.
            scale = imgsz if key in ("boxes", "kpts") else 1.0
            for reference in (value, folded[task][key]):
                diff = ((got[task][key] - reference) / scale).abs().max().item()
                assert diff <= 1e-4, (task, key, diff)
    one = network(images[:1], tasks=["layer"])
    assert list(one) == ["layer"] and one["layer"]["boxes"].shape[0] == 1


def _scores(report: dict) -> dict:
    return {(task, kind): (entry[kind]["map50"], entry[kind]["map"])
            for task, entry in report["tasks"].items() for kind in ("segm", "bbox")}


@pytest.mark.slow
def test_predictions_from_onnx_score_as_torch_on_the_demo_photos(exported):
    reports = {}
    for name, weights in (("torch", SHIPPED), ("onnx", exported)):
        predictor = Predictor(str(weights), conf=0.001, max_det=100)
        spec = list(predictor.specs.values())
        reports[name] = _scores(evaluate_model(predictor.predict, spec, DEMO, split=None,
                                               tasks=["state", "layer"], max_images=PHOTOS))
    assert reports["torch"].keys() == reports["onnx"].keys() == {
        (t, k) for t in ("state", "layer") for k in ("segm", "bbox")}
    assert reports["torch"][("state", "segm")][0] > 0.5  # the shipped model finds the shirts
    for key, (map50, map_) in reports["torch"].items():
        onnx50, onnx_ = reports["onnx"][key]
        assert abs(onnx50 - map50) <= 2e-3 and abs(onnx_ - map_) <= 2e-3, (key, reports)


@pytest.mark.slow
def test_predict_runs_an_onnx_file_as_a_user_types_it(exported, capsys, monkeypatch):
    monkeypatch.chdir(exported.parent)
    Path("photos").mkdir()
    for path in sorted((DEMO / "images").iterdir())[:2]:
        shutil.copy(path, "photos")
    runs = {}
    # The graph runs at one size, so the shipped file's parts crops (at another) stay out of
    # it: the ONNX file finds parts on the whole image, as the checkpoint does with crops off.
    assert "parts_crops_imgsz" not in json.loads(exported.with_suffix(".json").read_text())
    for weights, out, extra in (("model.onnx", "from-onnx", []),
                                ("teelab-tshirt-n", "from-torch", ["--parts-crops", "0"]),
                                ("teelab-tshirt-n", "from-torch-crops", [])):
        code, stdout, stderr = teelab_here(capsys, "predict", "photos", "--weights", weights,
                                           "--out", out, "--conf", "0.25", "--threads", "1",
                                           "--json", *extra)
        assert code == 0, stderr
        runs[out] = json.loads(stdout.splitlines()[-1])
    assert runs["from-onnx"]["images"] == 2
    assert runs["from-onnx"]["instances"] == runs["from-torch"]["instances"]
    assert runs["from-onnx"]["instances"]["state"] > 0
    # With its crops the checkpoint finds the same garments and more parts.
    crops = runs["from-torch-crops"]["instances"]
    assert crops["state"] == runs["from-torch"]["instances"]["state"]
    assert crops["parts"] > runs["from-torch"]["instances"]["parts"]


def _one_line_error(capsys, *args: str) -> str:
    code, _, stderr = teelab_here(capsys, *args)
    lines = stderr.strip().splitlines()
    assert code == 2 and len(lines) == 1, (args, stderr)
    assert lines[0].startswith("teelab: error: ") and "Traceback" not in stderr
    return lines[0]


def test_export_model_refuses_bad_input_in_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for suffix in (".json", ".safetensors"):
        shutil.copy(SHIPPED.with_suffix(suffix), tmp_path)
    cases = [
        (("export-model", "missing", "--out", "m.onnx"), "missing.json not found"),
        (("export-model", "teelab-tshirt-n", "--out", "m.pt"), "ends in .onnx"),
        # NAME.json beside NAME.safetensors is the checkpoint's own JSON: never overwritten.
        (("export-model", "teelab-tshirt-n", "--out", "teelab-tshirt-n.onnx"), "choose another --out"),
        (("export-model", "teelab-tshirt-n", "--format", "tflite", "--out", "m.onnx"), "invalid choice"),
        (("export-model", "teelab-tshirt-n", "--out", "no-such-folder/m.onnx"), "no such folder"),
    ]
    for args, fragment in cases:
        assert fragment in _one_line_error(capsys, *args), args
    assert json.loads((tmp_path / "teelab-tshirt-n.json").read_text()) == json.loads(
        SHIPPED.with_suffix(".json").read_text())
    assert not list(tmp_path.glob("*.onnx"))


def test_predict_refuses_an_onnx_file_whose_json_is_not_an_export(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("m.onnx").write_bytes(b"not onnx")
    shutil.copy(SHIPPED.with_suffix(".json"), "m.json")  # a checkpoint's JSON
    Path("photos").mkdir()
    cv2.imwrite("photos/a.png", np.zeros((32, 32, 3), np.uint8))
    args = ("predict", "photos", "--weights", "m.onnx", "--out", "p", "--threads", "1")
    assert "not the JSON of a teelab ONNX export" in _one_line_error(capsys, *args)
    Path("m.json").write_text(json.dumps({
        **json.loads(SHIPPED.with_suffix(".json").read_text()), "format": "teelab-onnx/1",
        "onnx": {"outputs": [{"name": "state.boxes", "task": "state", "key": "boxes"}]}}))
    assert "onnxruntime cannot load it" in _one_line_error(capsys, *args)
    assert not Path("p").exists()
