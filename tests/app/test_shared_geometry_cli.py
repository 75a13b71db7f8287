"""``--shared-geometry`` as a user types it: train, then eval and predict with the checkpoint;
``teelab experiment geometry`` at a tiny size; bad groups are one error line."""

from __future__ import annotations

import json

import pytest
import torch

from model.checkpoint import read_meta
from tests.app.test_model_commands import teelab_here
from tests.dataset_factory import make_dataset

torch.set_num_threads(1)
TINY = ("--imgsz", "64", "--batch", "2", "--workers", "0", "--threads", "1")


@pytest.fixture
def data(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    make_dataset(tmp_path / "data", n=6, seed=3, splits=["train", "train", "val"])
    return tmp_path


def test_a_shared_geometry_run_is_recorded_and_loads_for_eval_and_predict(data, capsys):
    code, _, err = teelab_here(capsys, "train", "--data", "data", "--shared-geometry", "state,layer",
                               "--epochs", "1", "--max-steps", "2", *TINY, "--out", "run")
    assert code == 0, err
    meta = read_meta(data / "run" / "best")
    assert meta["shared_geometry"] == [["state", "layer"]]
    assert read_meta(data / "run" / "last")["shared_geometry"] == [["state", "layer"]]
    metrics = [json.loads(line) for line in (data / "run" / "metrics.jsonl").read_text().splitlines()]
    assert set(metrics[0]["loss"]["state+layer"]) == {"box", "dfl", "seg"}
    assert set(metrics[0]["loss"]["layer"]) == {"cls"}

    code, out, err = teelab_here(capsys, "eval", "--data", "data", "--weights", "run/best",
                                 "--threads", "1", "--json")
    assert code == 0, err
    assert {"state", "layer", "parts"} <= set(json.loads(out)["tasks"])
    code, _, err = teelab_here(capsys, "predict", "data", "--weights", "run/best", "--out", "preds",
                               "--threads", "1")
    assert code == 0, err
    assert (data / "preds" / "state.json").is_file() and (data / "preds" / "layer.json").is_file()


def test_info_lists_the_shared_branch_once_and_it_costs_less(capsys):
    costs = {}
    for extra in ((), ("--shared-geometry", "state,layer")):
        code, out, err = teelab_here(capsys, "info", "--tasks", "state,layer,parts", *extra,
                                     "--imgsz", "320", "--json")
        assert code == 0, err
        costs[extra] = json.loads(out)
    separate, shared = costs[()], costs[("--shared-geometry", "state,layer")]
    assert list(shared["tasks"]) == ["state+layer", "parts"]
    assert shared["tasks"]["parts"] == separate["tasks"]["parts"]
    assert shared["backbone"] == separate["backbone"]
    # One neck, box, mask and Proto fewer; the two class branches stay.
    assert shared["tasks"]["state+layer"]["neck"] == separate["tasks"]["state"]["neck"]
    assert separate["tasks"]["state"]["head"]["params"] < shared["tasks"]["state+layer"]["head"]["params"] \
        < separate["tasks"]["state"]["head"]["params"] + separate["tasks"]["layer"]["head"]["params"]
    assert shared["gflops"] < separate["gflops"] and shared["params"] < separate["params"]


@pytest.mark.parametrize("args,message", [
    (("--shared-geometry", "state,nope"), "no task nope"),
    (("--shared-geometry", "state"), "two or more different tasks"),
    (("--shared-geometry", "state,layer", "--head", "yolov8", "--task-heads", "layer=hyctas"),
     "shares its branch"),
])
def test_a_bad_group_is_one_error_line(data, capsys, args, message):
    code, _, err = teelab_here(capsys, "train", "--data", "data", *args, "--epochs", "1",
                               "--max-steps", "1", *TINY, "--out", "bad")
    assert code == 2
    assert err.startswith("teelab: error:") and message in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_the_geometry_experiment_trains_both_arms_and_names_the_higher(data, capsys):
    make_dataset(data / "bench", n=2, seed=9, splits=["val"])
    code, _, err = teelab_here(capsys, "experiment", "geometry", "--data", "data", "--out", "geo",
                               "--score", "bench", "--epochs", "1", "--max-steps", "1", *TINY,
                               "--parallel")
    assert code == 0, err
    results = json.loads((data / "geo" / "results.json").read_text())
    arms = results["arms"]
    assert list(arms) == ["separate", "shared"]
    assert arms["shared"]["shared_geometry"] == [["state", "layer"]]
    assert arms["separate"]["shared_geometry"] == []
    assert read_meta(data / "geo" / "shared" / "best")["shared_geometry"] == [["state", "layer"]]
    for arm in arms.values():
        assert arm["steps"] == 1 and arm["cpu_seconds"] > 0
        assert {"state", "layer"} <= set(arm["scores"]["bench"]["tasks"])
    assert set(arms["shared"]["scores_own_nms"]) == {"bench"} and not arms["separate"]["scores_own_nms"]
    report = (data / "geo" / "report.md").read_text()
    for line in ("### val split", "### bench", "| shared, each task's own NMS |", "trained at the same time"):
        assert line in report
    assert "Higher on `bench`" in report or "both arms score the same" in report
    # A checkpoint that already shares geometry cannot be the separate arm's start.
    code, _, err = teelab_here(capsys, "experiment", "geometry", "--data", "data", "--out", "geo2",
                               "--weights", "geo/shared/best")
    assert code == 2 and "already shares geometry" in err
