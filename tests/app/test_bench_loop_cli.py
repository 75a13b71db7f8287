"""``teelab bench loop`` as the README shows it, on a few real-texture piles: the held-out
images are never served, each order starts from the same store, the real retrain job runs,
and the JSON and the plot have what DESIGN section 5 says."""

from __future__ import annotations

import json

import cv2
import pytest

from app.commands.bench_loop import table_lines
from labeller.records import image_ids, load_image
from labeller.workspace import Workspace
from static import STATIC_DIR
from tests.conftest import run_teelab

THREADS = {"OMP_NUM_THREADS": "1"}


@pytest.mark.slow
def test_bench_loop_runs_orders_from_one_start_and_scores_a_held_out_split(tmp_path):
    made = run_teelab("synth", "piles", "--n", "8", "--paste-from", STATIC_DIR / "demo",
                      "--scenes", "pile", "--pile-garments", "2-3", "--imgsz", "320", "--seed", "4",
                      cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    result = run_teelab("bench", "loop", "--data", "piles", "--rounds", "1", "--per-round", "3",
                        "--order", "label,uncertain", "--held-out", "2", "--epochs", "1",
                        "--threads", "1", "--out", "loop", "--plot", "loop.png", "--json",
                        cwd=tmp_path, env=THREADS)
    assert result.returncode == 0, result.stderr[-3000:]
    doc = json.loads(result.stdout)
    assert doc["data"] == "piles" and doc["start_model"].endswith("teelab-tshirt-n")
    assert doc["pool"] == 6 and doc["held_out"] == 2 and doc["tasks"] == ["state", "layer"]
    assert list(doc["orders"]) == ["label", "uncertain"]
    for rows in doc["orders"].values():
        assert [r["round"] for r in rows] == [0, 1] and [r["reviewed"] for r in rows] == [0, 3]
        start, first = rows
        assert start["tasks"] == doc["orders"]["label"][0]["tasks"]  # one start for every order
        for task in ("state", "layer"):
            assert 0.0 <= first["tasks"][task]["map50"] <= 1.0
            assert first["tasks"][task]["map"] <= first["tasks"][task]["map50"]
        assert start["actions_per_image"] is None
        assert first["actions_per_image"] == round(sum(first["actions"].values()) / 3, 3)
        assert first["actions"]["done"] == 3 and isinstance(first["promoted"], bool)
        assert start["heldout_actions"]["done"] == 2
        assert first["drawn_per_image"] == round(
            (first["actions"].get("draw", 0) + first["actions"].get("redraw", 0)) / 3, 3)
    held = set(json.loads((tmp_path / "loop/stamp.json").read_text())["held_out"])
    for order in ("label", "uncertain"):
        with Workspace.open(tmp_path / f"loop/order-{order}") as ws:
            names = {load_image(ws, i).file_name for i in image_ids(ws)}
            runs = run_teelab("models", "runs", "--workspace", tmp_path / f"loop/order-{order}",
                              "--json")
        assert len(names) == 6 and not names & held  # held-out images are never in the store
        assert [r["status"] for r in json.loads(runs.stdout)["runs"]] == ["finished"]
    plot = cv2.imread(str(tmp_path / "loop.png"))
    assert plot is not None and plot.shape[1] == 5 * 400  # state, layer, 2 actions, drawn

    kept = json.loads((tmp_path / "loop/loop.json").read_text())  # written after each round
    assert kept == {k: v for k, v in doc.items() if k != "plot"} and doc["plot"] == "loop.png"
    table = "\n".join(table_lines(doc))  # what the command prints without --json
    assert "| label | 1 | 3 |" in table and "state mAP50 / 50-95" in table


def test_bench_loop_refuses_bad_input_in_one_line(tmp_path):
    missing = run_teelab("bench", "loop", "--data", "nowhere", "--rounds", "1", "--per-round",
                         "1", "--order", "label", cwd=tmp_path)
    assert missing.returncode == 2
    assert missing.stderr.strip() == "teelab: error: nowhere: no such dataset folder"
    (tmp_path / "d").mkdir()
    unknown = run_teelab("bench", "loop", "--data", "d", "--rounds", "1", "--per-round", "1",
                         "--order", "label,hardest", cwd=tmp_path)
    assert unknown.returncode == 2 and unknown.stderr.count("\n") == 1
    assert unknown.stderr.startswith("teelab: error: unknown order hardest; orders: label, ")
