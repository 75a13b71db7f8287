"""One workspace, opened by a relative path, an absolute path and a symlink, from two
working directories: the store's paths mean the same each way (DESIGN section 7).

The demo is built with the relative path (``make demo``'s default, the case that broke),
then each way runs the demo again, ``serve``, ``train --from-active``, ``predict`` and
``export``, on SQLite and on PostgreSQL.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.cli import main
from labeller import demo
from labeller import training_runs as runs
from labeller.versions import active_model_version, list_model_versions
from labeller.workspace import Workspace
from tests.browser.conftest import free_port
from tests.dataset_factory import make_dataset
from tests.store_support import db_url  # noqa: F401

pytestmark = pytest.mark.slow

TINY_TRAIN = ["--tasks", "state", "--epochs", "1", "--imgsz", "64", "--batch", "2",
              "--workers", "0", "--no-preannotate"]


def teelab_in(cwd: Path, capsys, *args: str) -> str:
    """Runs ``teelab ARGS`` in this process with ``cwd`` as the working directory."""
    before = Path.cwd()
    os.chdir(cwd)
    try:
        code = main(list(args))
    finally:
        os.chdir(before)
    out = capsys.readouterr()
    assert code == 0, out.err
    return out.out


def start_serve(cwd: Path, workspace: str) -> tuple[subprocess.Popen, Path]:
    """``teelab serve`` from ``cwd``; it starts while the other commands run."""
    port = free_port()
    log = cwd / f"serve-{port}.log"
    with open(log, "w") as out:
        server = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--workspace",
                                   workspace, "--port", str(port)], cwd=cwd, stdout=out,
                                  stderr=subprocess.STDOUT,
                                  env={**os.environ, "PYTHONUNBUFFERED": "1"})
    return server, log


def served_active_model(server: subprocess.Popen, log: Path) -> str:
    """The server's first line, which names the active model (with why it cannot
    pre-annotate, where it cannot); then the server stops."""
    try:
        deadline = time.monotonic() + 90
        while "teelab: serving" not in log.read_text() and time.monotonic() < deadline:
            assert server.poll() is None, log.read_text()
            time.sleep(0.2)
        return log.read_text().split("active model: ", 1)[-1].splitlines()[0]
    finally:
        server.terminate()
        server.wait(timeout=20)


def stored_paths_are_inside(ws: Workspace) -> None:
    for version in list_model_versions(ws):
        if version.checkpoint is not None:
            assert version.checkpoint.startswith("models/"), version.checkpoint
            weights = version.checkpoint_path(ws).with_name(version.name + ".safetensors")
            assert weights.is_file(), weights
        if version.meta.get("run_dir"):
            assert version.meta["run_dir"].startswith("runs/"), version.meta
            assert ws.resolve(version.meta["run_dir"]).is_dir()
    for run in runs.list_runs(ws):
        if run.run_dir is not None:
            assert run.run_dir.startswith("runs/") and run.folder(ws).is_dir(), run.run_dir


def test_one_workspace_every_way_in(tmp_path, monkeypatch, capsys, db_url):  # noqa: F811
    home, other = tmp_path / "home", tmp_path / "elsewhere"
    home.mkdir()
    other.mkdir()
    (other / "link").symlink_to(home / "ws")
    photos = home / "photos"
    photos.mkdir()
    for source in sorted(demo.DEMO_PHOTOS.iterdir())[:2]:
        shutil.copy(source, photos / source.name)
    monkeypatch.setattr(demo, "DEMO_PHOTOS", photos)  # two photos keep it fast

    monkeypatch.chdir(home)
    ws, report = demo.build_demo(Path("ws"), db_url, scenes=2)
    assert (report.photos_added, report.scenes_added) == (2, 2) and report.images_annotated == 4
    ws.close()
    labelled = make_dataset(tmp_path / "labelled", n=4, splits=["train", "val"])
    assert labelled
    teelab_in(home, capsys, "import", str(tmp_path / "labelled"), "--workspace", "ws")

    ways = [(home, "ws"), (other, str(home / "ws")), (other, "link")]
    for index, (cwd, name) in enumerate(ways):
        monkeypatch.chdir(cwd)
        ws, again = demo.build_demo(Path(name), db_url)
        assert (again.photos_added, again.scenes_added, again.images_annotated) == (0, 0, 0)
        active = active_model_version(ws)
        assert active.checkpoint == f"models/{demo.SHIPPED_VERSION}"
        ws.close()
        monkeypatch.chdir(tmp_path)
        server = start_serve(cwd, name)
        trained = json.loads(teelab_in(cwd, capsys, "train", "--workspace", name,
                                       "--from-active", *TINY_TRAIN, "--json"))
        assert trained["training_set"]["splits"]["train"] > 0
        preds = f"preds-{index}"
        teelab_in(cwd, capsys, "predict", str(photos), "--weights",
                  f"{name}/models/{active.name}", "--out", preds)
        predicted = json.loads((cwd / preds / "state.json").read_text())
        assert len(predicted["images"]) == 2
        out = f"export-{index}"
        teelab_in(cwd, capsys, "export", out, "--workspace", name)
        exported = json.loads((cwd / out / "state.json").read_text())
        assert len(exported["images"]) == 8  # 2 photos, 2 scenes, 4 labelled images
        # Usable (no reason after the name); a promotion by the run may have raced it.
        served = served_active_model(*server)
        with Workspace.open(cwd / name) as ws:
            stored_paths_are_inside(ws)
            assert len(runs.list_runs(ws)) == index + 1
            assert served in {v.name for v in list_model_versions(ws)}, served

    with Workspace.open(home / "ws") as ws:
        versions = list_model_versions(ws)
        assert len(versions) == 1 + len(ways)
        stored_paths_are_inside(ws)
