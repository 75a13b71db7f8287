import json

import pytest

from common.files import write_json_atomic
from tests.conftest import run_teelab, teelab_here
from tests.dataset_factory import make_dataset
from tests.model.test_evaluate import as_predictions, direct_cocoeval


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    gt = tmp_path_factory.mktemp("gt")
    pred = tmp_path_factory.mktemp("pred")
    docs = make_dataset(gt, n=6, seed=2, splits=["train", "val"])
    preds = {}
    for task, doc in docs.items():
        preds[task] = as_predictions(doc, shift=lambda i: (3.0 * (i % 4), 1.0), score=lambda i: 0.9 - 0.05 * i)
        write_json_atomic(pred / f"{task}.json", preds[task])
    return gt, pred, docs, preds


def test_eval_json_agrees_with_plain_cocoeval(folders):
    gt, pred, docs, preds = folders
    done = run_teelab("eval", "--data", gt, "--predictions", pred, "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert set(report) >= {"tasks", "fps"} and set(report["tasks"]) == {"state", "layer", "parts"}
    for task, doc in docs.items():
        val_ids = [img["id"] for img in doc["images"] if img["split"] == "val"]
        for iou_type in ("segm", "bbox"):
            stats = direct_cocoeval(gt / f"{task}.json", preds[task], iou_type, val_ids)
            scores = report["tasks"][task][iou_type]
            assert (scores["map"], scores["map50"]) == (stats[0], stats[1])
            assert set(scores["per_class"]) and all(set(v) == {"map50", "map"} for v in scores["per_class"].values())


def test_eval_prints_a_table(folders, capsys):
    gt, pred, _, _ = folders
    code, out, err = teelab_here(capsys, "eval", "--data", gt, "--predictions", pred, "--split", "all",
                           "--tasks", "parts")
    assert code == 0, err
    assert "parts: 6 images" in out and "top-half" in out and "mask mAP50-95" in out
    assert "state" not in out


def _one_error_line(result, *fragments):
    code, _, err = result
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("teelab: error:"), err
    for fragment in fragments:
        assert fragment in lines[0]


def test_bad_input_is_one_line_and_exit_2(folders, tmp_path, capsys):
    _, pred, _, _ = folders
    no_images = tmp_path / "no-images"
    no_images.mkdir()
    _one_error_line(teelab_here(capsys, "eval", "--data", no_images, "--predictions", pred), "no images/")
    (no_images / "images").mkdir()
    _one_error_line(teelab_here(capsys, "eval", "--data", no_images, "--predictions", pred), "no task file")
    _one_error_line(teelab_here(capsys, "eval", "--data", no_images, "--weights", "x", "--imgsz", "100"),
                    "multiple of 32")
    _one_error_line(teelab_here(capsys, "eval", "--data", no_images, "--weights", tmp_path / "x.safetensors"),
                    "x.json not found")
    # The same through a real process: one line on stderr, exit 2.
    done = run_teelab("eval", "--data", no_images, "--predictions", pred)
    _one_error_line((done.returncode, done.stdout, done.stderr), "no task file")
