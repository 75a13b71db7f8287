"""grasp.json from teelab synth, and teelab eval's grasp scores on it."""

import json

import numpy as np
import pytest
from pycocotools.coco import COCO

from common.errors import TeelabError
from common.files import read_json, write_json_atomic
from labeller.grasp import load_profile
from labeller.grasp_eval import _mask, evaluate_grasp, format_grasp
from model.data import dataset_folder as df
from tests.conftest import run_teelab


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("grasp")
    # Run from the folder, with relative paths, as the README has it.
    done = run_teelab("synth", "piles", "--n", "18", "--seed", "5", "--imgsz", "192", "--json", cwd=root)
    assert done.returncode == 0, done.stderr
    return root / "piles", json.loads(done.stdout)


def load(folder, task):
    return read_json(df.task_file(folder, task))


def test_grasp_json_is_coco_keypoints_on_visible_qualifying_garments(synth):
    out, report = synth
    coco = COCO(str(out / "grasp.json"))  # pycocotools loads it as it is
    profile = load_profile()
    assert [c["name"] for c in coco.dataset["categories"]] == profile.names
    assert report["annotations"]["grasp"] == len(coco.dataset["annotations"]) > 0
    state, layer = load(out, "state"), load(out, "layer")
    garments = {a["id"]: a for a in state["annotations"]}
    layers = {a["id"]: layer["categories"][a["category_id"] - 1]["name"] for a in layer["annotations"]}
    images = {img["id"]: img for img in state["images"]}
    assert [img["file_name"] for img in coco.dataset["images"]] == [img["file_name"] for img in state["images"]]
    seen_actions = set()
    for ann in coco.dataset["annotations"]:
        action = profile.action(coco.cats[ann["category_id"]]["name"])
        seen_actions.add(action.name)
        garment = garments[ann["garment_id"]]
        assert garment["image_id"] == ann["image_id"]
        assert layers[garment["id"]] in action.layers
        assert action.rule_for(ann["state"]) is not None
        assert state["categories"][garment["category_id"] - 1]["name"] == ann["state"]
        points = np.asarray(ann["keypoints"]).reshape(-1, 3)
        assert len(points) == action.points == ann["num_keypoints"]
        image = images[ann["image_id"]]
        visible = _mask(garment["segmentation"], image["height"], image["width"])
        for x, y, v in points:
            assert v == 2 and visible[int(y), int(x)], (ann, x, y)
    assert seen_actions == set(profile.names)


def test_grasp_json_is_not_a_training_task(synth):
    out, _ = synth
    assert df.find_tasks(out) == ["layer", "parts", "state"]


def as_predictions(doc: dict, shift: int = 0) -> dict:
    """The truth as a predictions file (score 1), every shape moved ``shift`` pixels right."""
    anns = []
    for ann in doc["annotations"]:
        seg = [[v + (shift if i % 2 == 0 else 0) for i, v in enumerate(ring)] for ring in ann["segmentation"]]
        x, y, w, h = ann["bbox"]
        anns.append({**ann, "segmentation": seg, "bbox": [x + shift, y, w, h], "score": 1.0})
    return {**doc, "annotations": anns}


def write_predictions(out, folder, shift):
    folder.mkdir()
    for task in ("state", "layer", "parts"):
        write_json_atomic(df.task_file(folder, task), as_predictions(load(out, task), shift))


@pytest.mark.slow
def test_the_truth_itself_scores_full_pck_and_a_shifted_one_does_not(synth, tmp_path):
    out, _ = synth
    write_predictions(out, tmp_path / "exact", 0)
    write_predictions(out, tmp_path / "shifted", 12)
    done = run_teelab("eval", "--data", out, "--predictions", tmp_path / "exact", "--split", "all", "--json")
    assert done.returncode == 0, done.stderr
    exact = json.loads(done.stdout)["grasp"]
    shifted = evaluate_grasp(out, tmp_path / "shifted", split="all")
    for action, modes in exact["actions"].items():
        row = modes["with_fallback"]
        # Two-point rules on symmetric shapes (a folded rectangle's two diagonals) leave
        # some doubt, which a smoothed outline can tip either way.
        assert row["garments"] > 0 and row["pck"] >= (0.9 if action == "pick-top" else 0.8), (action, row)
        assert row["wrong_share"] <= 0.05 and row["occluded_share"] == 0.0, (action, row)
        assert modes["parts_only"]["pck"] <= row["pck"]
        assert shifted["actions"][action]["with_fallback"]["pck"] < row["pck"] - 0.2, action
    pick = exact["actions"]["pick-top"]["with_fallback"]
    assert sum(s["garments"] for s in pick["per_state"].values()) == pick["garments"]
    lines = format_grasp(exact)
    assert lines[0].startswith(f"grasp: {exact['images']} images")
    assert any(line.startswith("  pick-top    with_fallback  PCK") for line in lines)


@pytest.mark.slow
def test_true_parts_scores_the_models_garments_with_the_datas_own_parts(synth, tmp_path):
    out, _ = synth
    # Exact garments and layers, no parts at all: only the mask fallback can place points.
    folder = tmp_path / "no-parts"
    folder.mkdir()
    for task in ("state", "layer"):
        write_json_atomic(df.task_file(folder, task), as_predictions(load(out, task)))
    write_json_atomic(df.task_file(folder, "parts"), {**load(out, "parts"), "annotations": []})
    report = evaluate_grasp(out, folder, split="all")
    pick = report["actions"]["pick-top"]
    assert pick["parts_only"]["proposals"] == 0
    assert pick["true_parts"]["pck"] >= 0.9 > pick["with_fallback"]["pck"] + 0.2, pick
    assert any(line.startswith("  pick-top    true_parts     PCK") for line in format_grasp(report))
    # A data folder without its parts has no such row.
    bare = tmp_path / "bare"
    bare.mkdir()
    for task in ("state", "layer", df.GRASP_TASK):
        write_json_atomic(df.task_file(bare, task), load(out, task))
    assert set(evaluate_grasp(bare, folder, split="all")["actions"]["pick-top"]) == {"with_fallback", "parts_only"}


def test_a_predictions_folder_without_state_is_one_error(synth, tmp_path):
    out, _ = synth
    (tmp_path / "empty").mkdir()
    with pytest.raises(TeelabError, match="no state.json"):
        evaluate_grasp(out, tmp_path / "empty", split="all")


def test_eval_of_layer_alone_skips_grasp(synth, tmp_path):
    out, _ = synth
    (tmp_path / "layer-only").mkdir()
    write_json_atomic(df.task_file(tmp_path / "layer-only", "layer"), as_predictions(load(out, "layer")))
    done = run_teelab("eval", "--data", out, "--predictions", tmp_path / "layer-only", "--split", "all", "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert set(report["tasks"]) == {"layer"} and "grasp" not in report


def test_importing_a_synth_folder_refuses_nothing(synth):
    out, _ = synth
    done = run_teelab("import", out.name, "--workspace", "ws", "--json", cwd=out.parent)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["refused"] == 0 and "grasp" not in done.stderr, (report, done.stderr)
