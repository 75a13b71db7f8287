"""Small dataset folders with hostile items in them, and ``teelab`` run as a user would run
it, in a subprocess whose address space is capped (the memory classes of issue 14)."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from tests.conftest import REPO

W, H = 64, 48
MEMORY_LIMIT = 1536 * 2**20  # 1.5 GB of address space
SQUARE = [[5, 5, 30, 5, 30, 30, 5, 30]]


def write_image(path: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))


def entry(image_id, name: str) -> dict:
    return {"id": image_id, "file_name": name, "width": W, "height": H}


def annotation(ann_id, image_id, segmentation=None, **keys) -> dict:
    ann = {"id": ann_id, "image_id": image_id, "category_id": 1,
           "segmentation": SQUARE if segmentation is None else segmentation,
           "bbox": [5, 5, 25, 25], "area": 625, "iscrowd": 0}
    ann.update(keys)
    return ann


def state_file(folder: Path, images: list[dict], annotations: list[dict]) -> None:
    """``folder/state.json`` (written as text, so that ``Infinity`` can be in it)."""
    doc = {"images": images, "annotations": annotations,
           "categories": [{"id": 1, "name": "flat"}, {"id": 2, "name": "strip"}]}
    (folder / "state.json").write_text(json.dumps(doc), encoding="utf-8")


def good_images(folder: Path, names: list[str]) -> list[dict]:
    """Writes ``names`` under ``folder/images`` and returns their entries (ids 1..n)."""
    for i, name in enumerate(names):
        write_image(folder / "images" / name, i + 100)
    return [entry(i + 1, name) for i, name in enumerate(names)]


def _capped() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def run_capped(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    """``teelab ARGS`` from ``cwd`` with 1.5 GB of address space and a time limit."""
    return subprocess.run([sys.executable, "-m", "app.cli", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, preexec_fn=_capped,
                          env={**os.environ, "PYTHONPATH": str(REPO)})


def assert_one_line_error(result: subprocess.CompletedProcess, *names: str) -> None:
    """Exit 2, one ``teelab: error:`` line on stderr, no traceback, each name reported."""
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stderr, result.stderr[-2000:]
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("teelab: error: "), result.stderr[-2000:]
    for name in names:
        assert name in result.stdout, (name, result.stdout)


def imported(result: subprocess.CompletedProcess) -> dict:
    """``import --json``'s counts."""
    return json.loads(result.stdout)


def refused_reasons(report: dict) -> dict[str, str]:
    reasons: dict[str, str] = {}
    for item in report["refused_items"]:
        reasons[item["file"]] = (reasons.get(item["file"], "") + " " + item["reason"]).strip()
    return reasons
