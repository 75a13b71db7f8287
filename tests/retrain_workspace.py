"""A workspace for retrain tests: ``teelab synth`` images, some imported with their labels
(reviewed) and the rest without (pre-annotated), and a weak model trained for one epoch on
the reviewed ones, registered as the active ``v1``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from labeller.importer import import_source
from labeller.preannotate import preannotate
from labeller.versions import register_model_version
from labeller.workspace import Workspace
from tests.conftest import run_teelab

THREADS = {"OMP_NUM_THREADS": "1"}  # on a shared, loaded CPU one torch thread trains fastest


def subset(src: Path, names: set[str], out: Path) -> Path:
    """A dataset folder with only the images ``names`` of ``src`` and their labels."""
    (out / "images").mkdir(parents=True)
    for task_file in src.glob("*.json"):
        doc = json.loads(task_file.read_text())
        ids = {i["id"] for i in doc["images"] if i["file_name"] in names}
        doc["images"] = [i for i in doc["images"] if i["id"] in ids]
        doc["annotations"] = [a for a in doc["annotations"] if a["image_id"] in ids]
        (out / task_file.name).write_text(json.dumps(doc))
    for name in names:
        shutil.copy(src / "images" / name, out / "images" / name)
    return out


def build_retrain_workspace(root: Path, n_images: int, n_reviewed: int, imgsz: int,
                            tasks: list[str], seed: int = 3) -> Path:
    """Writes ``root/ws`` (closed): ``n_reviewed`` images imported with their labels,
    ``n_images - n_reviewed`` imported bare and pre-annotated by ``v1``, the active model,
    trained for one epoch at ``imgsz`` on the reviewed ones. Returns the workspace path."""
    result = run_teelab("synth", root / "synth", "--n", n_images, "--imgsz", imgsz, "--seed", seed)
    assert result.returncode == 0, result.stderr
    names = sorted(p.name for p in (root / "synth/images").iterdir())
    reviewed = subset(root / "synth", set(names[:n_reviewed]), root / "reviewed")
    plain = root / "plain"
    plain.mkdir()
    for name in names[n_reviewed:]:
        shutil.copy(root / "synth/images" / name, plain / name)
    result = run_teelab("train", "--data", reviewed, "--tasks", ",".join(tasks), "--imgsz",
                        imgsz, "--epochs", 1, "--batch", 4, "--workers", 0, "--out",
                        root / "weak", env=THREADS)
    assert result.returncode == 0, result.stderr
    path = root / "ws"
    with Workspace.create(path) as ws:
        assert len(import_source(ws, reviewed).image_ids) == n_reviewed
        assert len(import_source(ws, plain).image_ids) == n_images - n_reviewed
        for suffix in (".safetensors", ".json"):
            shutil.copy(root / "weak" / f"best{suffix}", ws.models_dir / f"v1{suffix}")
        register_model_version(ws, "v1", checkpoint=(ws.models_dir / "v1").resolve(),
                               status="active")
        assert preannotate(ws, "v1").stored == n_images - n_reviewed
    return path
