"""The loop learns: a 3-task model trained for a few CPU minutes on 12 synthetic scenes
finds the ``state`` garments of its own training images (mask mAP50 >= 0.5).

It shows learning, not accuracy: augmentation is off, the scenes are the simpler kinds
(single garments and garments with gaps), and the score is on the training images.
"""

from __future__ import annotations

import pytest
import torch

from app.cli import main
from model.checkpoint import load_checkpoint
from model.train.loop import TrainConfig, train
from model.train.trainer_parts import score_model

IMGSZ = 192
SCENES = 12
# SGD at YOLOv8's lr0 learned fastest of the settings tried (AdamW 1.5e-3..6e-3, batch 2,
# yolov8 heads, 30-60 epochs). 24 scenes (19 training images, 240 steps) sat near the bar:
# 0.36 and 0.58 on synth seeds 1 and 2, and seed 1 moved from 0.21 to 0.46 with the OpenCV
# release that drew it. 12 scenes (10 training images, 80 epochs of 2 steps) memorise with
# room to spare: 0.85 / 0.91 / 0.78 / 0.76 on seeds 1-4 at 256 px (opencv-python-headless
# 5.1.0.95). At 192 px, 0.71 / 0.97 / 0.97 / 0.75, in 155-169 s of training with two runs
# side by side, against 291 s alone at 256 px: this test was the suite's longest. 60 epochs
# fell to 0.09-0.39: the memorising happens in the last quarter of the cosine schedule.
SETTINGS = dict(imgsz=IMGSZ, epochs=80, batch=4, optimizer="sgd", lr=0.01, seed=1,
                augment="off", parts_crops=False, workers=0, threads=1, val_every=1000,
                val_images=1)


@pytest.mark.slow
def test_three_tasks_fit_their_training_images(tmp_path):
    torch.set_num_threads(1)
    data = tmp_path / "synth"
    assert main(["synth", str(data), "--n", str(SCENES), "--seed", "1", "--imgsz", str(IMGSZ),
                 "--scenes", "single,gaps"]) == 0
    result = train(TrainConfig(data=data, out=tmp_path / "run", **SETTINGS))
    model, _ = load_checkpoint(result.last)
    assert list(model.specs) == ["layer", "parts", "state"]
    report = score_model(model, list(model.specs), data, IMGSZ, split="train")
    state = report["tasks"]["state"]["segm"]
    print({task: round(scores["segm"]["map50"], 3) for task, scores in report["tasks"].items()})
    assert report["tasks"]["state"]["images"] >= 8
    assert state["map50"] >= 0.5, report["tasks"]["state"]
