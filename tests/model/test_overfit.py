"""End to end on CPU: a 3-task model overfits 4 synthetic images, and Predictor finds them.

The images are drawn here with cv2 (coloured polygons on a noisy background), smaller
than the input so the letterbox pads them; boxes and masks are exact by construction.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from model.data.letterbox import letterbox
from model.net.box_ops import pairwise_iou
from model.net.build import build_model
from model.net.tasks import TaskSpec
from model.predictor import Predictor
from model.train.multitask_loss import MultiTaskLoss
from tests.conftest import REPO

IMGSZ = 96
HEIGHT, WIDTH = 72, 96  # originals: letterboxed with 12 px of pad above and below
STEPS = 40
PARTS_TOP, PARTS_BOTTOM = 2, 3  # "top-half", "bottom-half"


def schema_specs() -> list[TaskSpec]:
    schema = json.loads((REPO / "static/schema/tshirt.json").read_text())
    return [TaskSpec(t["name"], t["type"], tuple(t["classes"])) for t in schema["tasks"]]


def mask_box(mask: np.ndarray) -> list[float]:
    ys, xs = np.nonzero(mask)
    return [float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)]


def draw_scene(seed: int) -> tuple[np.ndarray, dict[str, list[tuple[np.ndarray, int]]]]:
    """Two polygons side by side. Returns the BGR image and, per task, (mask, class) pairs."""
    rng = np.random.default_rng(seed)
    background = rng.integers(60, 120, 3)
    image = np.clip(background + rng.normal(0, 6, (HEIGHT, WIDTH, 3)), 0, 255).astype(np.uint8)
    labels: dict[str, list[tuple[np.ndarray, int]]] = {"state": [], "layer": [], "parts": []}
    for k, centre_x in enumerate((0.3, 0.72)):
        cx = centre_x * WIDTH + rng.uniform(-4, 4)
        cy = 0.5 * HEIGHT + rng.uniform(-6, 6)
        angles = np.linspace(0, 2 * np.pi, 5 + k, endpoint=False) + rng.uniform(0, 1)
        radii = rng.uniform(0.16, 0.24, 5 + k) * WIDTH
        points = np.stack((cx + 0.9 * radii * np.cos(angles), cy + 1.1 * radii * np.sin(angles)), 1)
        points = points.astype(np.int32)
        mask = np.zeros((HEIGHT, WIDTH), np.uint8)
        cv2.fillPoly(mask, [points], 1)
        cv2.fillPoly(image, [points], [int(c) for c in rng.integers(150, 255, 3)])
        mask = mask.astype(bool)
        labels["state"].append((mask, (seed + k) % 6))
        labels["layer"].append((mask, k % 2))
        middle = int(sum(mask_box(mask)[1::2]) // 2)
        top, bottom = mask.copy(), mask.copy()
        top[middle:], bottom[:middle] = False, False
        labels["parts"] += [(top, PARTS_TOP), (bottom, PARTS_BOTTOM)]
    return image, labels


def training_batch(scenes: list) -> dict:
    """The batch format of model/data/datasets.py, built by hand from the drawn scenes."""
    images, tasks = [], {}
    for i, (image, labels) in enumerate(scenes):
        tensor_ready, _, (pad_x, pad_y) = letterbox(image, IMGSZ)
        images.append(tensor_ready)
        for task, instances in labels.items():
            entry = tasks.setdefault(task, {"batch_idx": [], "cls": [], "boxes": [], "masks": []})
            for mask, class_id in instances:
                canvas = np.zeros((IMGSZ, IMGSZ), np.float32)
                canvas[pad_y:pad_y + HEIGHT, pad_x:pad_x + WIDTH] = mask
                small = cv2.resize(canvas, (IMGSZ // 4, IMGSZ // 4), interpolation=cv2.INTER_AREA)
                entry["batch_idx"].append(i)
                entry["cls"].append(class_id)
                entry["boxes"].append(mask_box(canvas > 0))
                entry["masks"].append(small > 0.5)
    return {
        "images": torch.from_numpy(np.stack(images)),
        "tasks": {task: {"labelled": torch.ones(len(scenes), dtype=torch.bool),
                         "batch_idx": torch.tensor(entry["batch_idx"]),
                         "cls": torch.tensor(entry["cls"]),
                         "boxes": torch.tensor(entry["boxes"]),
                         "masks": torch.from_numpy(np.stack(entry["masks"]).astype(np.uint8))}
                  for task, entry in tasks.items()},
    }


def recalibrate_batchnorm(model: torch.nn.Module, images: torch.Tensor) -> None:
    """Sets BN running statistics to those of ``images``, so eval mode sees what training
    saw (40 steps at momentum 0.03 leave them far from the batch's)."""
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.reset_running_stats()
            module.momentum = None  # cumulative average: one pass gives the batch's stats
    model.train()
    with torch.no_grad():
        model(images)


@pytest.fixture
def one_thread():
    # On a shared 2-core machine two busy-waiting intra-op threads are ~10x slower than one.
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.mark.slow
def test_three_task_model_overfits_four_images(one_thread):
    torch.manual_seed(0)
    scenes = [draw_scene(seed) for seed in range(4)]
    batch = training_batch(scenes)
    model = build_model(schema_specs(), scale="n", head="hyctas")
    loss_fn = MultiTaskLoss(model)
    optimiser = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.0)

    model.train()
    losses = []
    for _ in range(STEPS):
        total, report = loss_fn(model(batch["images"]), batch)
        optimiser.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        optimiser.step()
        losses.append(total.item())
    assert all(np.isfinite(losses))
    assert losses[-1] <= 0.2 * losses[0], f"loss went {losses[0]:.2f} -> {losses[-1]:.2f}"
    assert set(report) == {"state", "layer", "parts"}

    recalibrate_batchnorm(model, batch["images"])
    predictor = Predictor(model, imgsz=IMGSZ, conf=0.25)
    predictions = predictor.predict([image for image, _ in scenes])
    assert not predictor.model.training and predictor.model is not model  # a folded copy runs
    for (_, labels), per_task in zip(scenes, predictions, strict=True):
        for task, instances in labels.items():
            found = per_task[task]
            assert found, f"{task}: nothing predicted"
            gt_boxes = torch.tensor([mask_box(mask) for mask, _ in instances])
            iou = pairwise_iou(gt_boxes, torch.tensor([p.box for p in found]))
            for g, (mask, class_id) in enumerate(instances):
                same_class = [k for k, p in enumerate(found) if p.class_id == class_id]
                assert same_class, f"{task}: no prediction of class {class_id}"
                best = max(same_class, key=lambda k: iou[g, k].item())
                assert iou[g, best] > 0.5, f"{task}: best box IoU {iou[g, best]:.2f}"
                predicted = found[best].mask
                assert predicted.shape == (HEIGHT, WIDTH)
                mask_iou = (predicted & mask).sum() / (predicted | mask).sum()
                assert mask_iou > 0.5, f"{task}: mask IoU {mask_iou:.2f}"
