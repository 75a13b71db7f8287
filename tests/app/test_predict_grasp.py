"""``teelab predict --grasp ACTION``: one JSON line per image, with the shipped model."""

import json
from pathlib import Path

import cv2
import pytest

from labeller.grasp import garments_from_predictions, load_profile, propose
from model.predictor import Predictor
from tests.conftest import run_teelab

SHIPPED = Path(__file__).resolve().parents[2] / "static" / "models" / "teelab-tshirt-n"


@pytest.fixture(scope="module")
def piles(tmp_path_factory):
    root = tmp_path_factory.mktemp("grasp-predict")
    done = run_teelab("synth", "piles", "--n", "3", "--seed", "4", "--imgsz", "256", "--scenes", "single,gaps",
                      cwd=root)
    assert done.returncode == 0, done.stderr
    return root


@pytest.mark.slow
def test_one_line_per_image_in_the_design_format(piles):
    # The README's arguments, relative to where the command runs.
    done = run_teelab("predict", "piles", "--weights", SHIPPED, "--grasp", "pick-top", "--out", "out/pick.jsonl",
                      "--json", "--threads", "1", cwd=piles)
    assert done.returncode == 0, done.stderr
    lines = [json.loads(line) for line in (piles / "out" / "pick.jsonl").read_text().splitlines()]
    names = sorted(p.name for p in (piles / "piles" / "images").iterdir())
    assert [line["image"] for line in lines] == names
    summary = json.loads(done.stdout)
    assert summary["images"] == 3 and summary["proposals"] == sum(len(line["proposals"]) for line in lines) > 0
    profile = load_profile()
    predictor = Predictor(SHIPPED)

    for line in lines:
        assert set(line) == {"image", "action", "proposals"} and line["action"] == "pick-top"
        image = cv2.imread(str(piles / "piles" / "images" / line["image"]))
        h, w = image.shape[:2]
        expected = propose(garments_from_predictions(predictor.predict(image)[0], profile.min_garment_score),
                           profile, "pick-top")
        # The same proposals; scores to 1e-4, since the CLI's one torch thread and this
        # process's several sum the network's floats in another order.
        got = [{**p, "score": pytest.approx(p["score"], abs=1e-4)} for p in line["proposals"]]
        assert [p.to_json() for p in expected] == got
        scores = [p["score"] for p in line["proposals"]]
        assert scores == sorted(scores, reverse=True) and all(0 < s <= 1 for s in scores)
        for proposal in line["proposals"]:
            assert set(proposal) == {"points", "garment_id", "score", "rule"}
            assert proposal["rule"].startswith("pick-top: ")
            assert len(proposal["points"]) == 1
            assert all(0 <= x < w and 0 <= y < h for x, y in proposal["points"])


def _one_error_line(done, fragment):
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("teelab: error: ") and fragment in lines[0], done.stderr


@pytest.mark.slow  # four subprocesses, each loading torch
def test_bad_grasp_input_is_one_line(piles):
    weights = str(SHIPPED)
    _one_error_line(run_teelab("predict", "piles", "--weights", weights, "--grasp", "wave", "--out", "x.jsonl",
                               cwd=piles), "unknown grasp action 'wave'")
    (piles / "folder").mkdir(exist_ok=True)
    _one_error_line(run_teelab("predict", "piles", "--weights", weights, "--grasp", "spread", "--out", "folder",
                               cwd=piles), "is a folder")
    (piles / "kept.jsonl").write_text("keep me\n")
    _one_error_line(run_teelab("predict", "piles", "--weights", weights, "--grasp", "spread", "--out",
                               "kept.jsonl", cwd=piles), "exists (use --force")
    assert (piles / "kept.jsonl").read_text() == "keep me\n"
    (piles / "bad-profile.json").write_text("{not json")
    _one_error_line(run_teelab("predict", "piles", "--weights", weights, "--grasp", "spread", "--out", "y.jsonl",
                               "--grasp-profile", "bad-profile.json", cwd=piles), "malformed JSON")
