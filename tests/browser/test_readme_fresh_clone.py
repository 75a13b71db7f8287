"""The README's commands exactly as printed, in a fresh ``git clone`` of this checkout's HEAD.

``make demo`` (the port from ``DEMO_ARGS``, the only addition) builds the venv from pip's
wheel cache and the demo workspace at its default relative path, then serves; Chromium
must see a real photo with a good proposal first, and the line that says what to do. A
second ``make demo`` must then reuse that workspace (this replaced tests/app/test_demo.py,
which built a demo workspace of its own). Then ``teelab --help`` and every line of the
README's 10-line tour run in the clone, in order, each as printed: ``~`` is a temporary HOME
whose ``photos/`` is a small synthetic set, and ``ws`` holds the shipped weights as ``v1`` at
64 px (the tour names ``ws/models/v1``).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from pycocotools.coco import COCO
from sqlalchemy import func, select

from db.models import Image, Label
from labeller.demo import DEMO_PHOTOS, SHIPPED_MODEL, SHIPPED_VERSION
from labeller.versions import active_model_version, register_model_version
from labeller.workspace import Workspace
from model.checkpoint import checkpoint_paths, read_meta
from tests.browser import ui
from tests.browser.conftest import free_port
from tests.browser.store_reads import StoreReader, mask_of
from tests.conftest import REPO

pytestmark = pytest.mark.slow

README = REPO / "README.md"
DEMO_WORKSPACE = "teelab-workspace"  # `teelab demo`'s default, relative to the clone
RESULTS = REPO / "docs" / "bench-results" / "make-demo.json"
FIRST_STEPS_SHOWN = "Click a garment to select it, press Y to accept its proposal"
PAGE_LIMIT_S = 1800  # a guard, not a target: the venv alone took 10 min at load 15


def readme_block(after: str) -> list[str]:
    """The commands of the first code block after the line ``after``, comments cut off."""
    text = README.read_text(encoding="utf-8")
    start = text.index(after)
    block = re.search(r"```\n(.*?)```", text[start:], re.S).group(1)
    return [line.split("  #")[0].strip() for line in block.splitlines() if line.strip()]


def clean_env(**extra: str) -> dict[str, str]:
    """This process's environment without the suite's venv, as a new user's shell has it."""
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env["PATH"] = os.pathsep.join(p for p in env["PATH"].split(os.pathsep)
                                  if not p.rstrip("/").endswith(".venv/bin"))
    return {**env, **extra}


def wait_http(url: str, process: subprocess.Popen, log: Path, limit_s: float) -> None:
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError(f"exited {process.returncode}: {log.read_text()[-3000:]}")
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.5)
    raise AssertionError(f"no page at {url} after {limit_s} s: {log.read_text()[-3000:]}")


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.killpg(process.pid, signal.SIGTERM)
    process.wait(timeout=30)


def best_iou_with_truth(record) -> float:
    """The best mask IoU of the image's model proposals with the photo's ground truth."""
    coco = COCO(str(DEMO_PHOTOS.parent / "state.json"))
    (entry,) = [i for i in coco.dataset["images"] if i["file_name"] == record.file_name]
    truth = coco.annToMask(coco.loadAnns(coco.getAnnIds(imgIds=entry["id"]))[0]).astype(bool)
    best = 0.0
    for shape in record.shapes:
        if any(label.source == "model" for label in shape.labels.values()):
            mask = mask_of(shape, record.width, record.height)
            best = max(best, (mask & truth).sum() / max(1, (mask | truth).sum()))
    return best


def check_demo_page(browser, port: int, clone: Path) -> dict:
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    store = StoreReader(clone / DEMO_WORKSPACE)
    try:
        image_id = ui.sign_in(page, f"http://127.0.0.1:{port}/?fixedDpr=1", "newcomer")
        record = store.image(image_id)
        photos = {p.name for p in DEMO_PHOTOS.iterdir()}
        assert record.file_name in photos, f"the queue opens on {record.file_name}, not a photo"
        iou = best_iou_with_truth(record)
        assert iou >= 0.5, f"the first photo's best proposal has mask IoU {iou:.2f}"
        _, with_overlay, bare = ui.measure_image(page, record.width, record.height)
        assert np.abs(with_overlay.astype(int) - bare.astype(int)).mean() > 1
        assert FIRST_STEPS_SHOWN in ui.panel_text(page)
        return {"first_image": record.file_name, "first_iou": round(float(iou), 3)}
    finally:
        store.close()
        context.close()


def make_demo(browser, clone: Path, log: Path) -> dict:
    (command,) = readme_block("# teelab\n")[:1]
    assert command == "make demo"
    port = free_port()
    started = time.monotonic()
    with open(log, "w") as out:
        make = subprocess.Popen([*shlex.split(command), f"DEMO_ARGS=--port {port}"], cwd=clone,
                                stdout=out, stderr=subprocess.STDOUT, env=clean_env(),
                                start_new_session=True)
    try:
        wait_http(f"http://127.0.0.1:{port}/", make, log, PAGE_LIMIT_S)
        served = time.monotonic() - started
        shown = check_demo_page(browser, port, clone)
        return {**shown, "make_demo_to_served_s": round(served, 1),
                "make_demo_to_page_s": round(time.monotonic() - started, 1)}
    finally:
        stop(make)


def check_demo_reused(clone: Path, log: Path) -> None:
    """What ``make demo`` built (64 images, the shipped model active, proposals), and that
    a second ``make demo`` reuses it: nothing added, nothing pre-annotated again."""
    assert "24 photos and 40 synthetic scenes added" in log.read_text(), log.read_text()[-3000:]
    with Workspace.open(clone / DEMO_WORKSPACE) as ws:
        assert active_model_version(ws).name == SHIPPED_VERSION
        with ws.session() as session:
            images = session.scalar(select(func.count()).select_from(Image))
            proposals = session.scalar(select(func.count()).select_from(Label)
                                       .where(Label.status == "proposed"))
    assert images == 64 and proposals > 0
    # As a newcomer runs it again: the README's command, told only not to serve this time.
    again = subprocess.run(["make", "demo", "DEMO_ARGS=--no-serve"], cwd=clone, env=clean_env(),
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert "0 photos and 0 synthetic scenes added; 0 images pre-annotated" in again.stdout


def prepare_tour(clone: Path, home: Path) -> dict[str, str]:
    """~/photos: 6 synthetic 64-px scenes with labels; ws: the shipped model as v1, active."""
    env = clean_env(HOME=str(home), PATH=f"{clone / '.venv/bin'}{os.pathsep}"
                    f"{clean_env()['PATH']}")
    made = subprocess.run(["teelab", "synth", str(home / "photos"), "--n", "6", "--imgsz", "64",
                           "--seed", "5"], cwd=clone, env=env, capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    with Workspace.create(clone / "ws") as ws:
        weights, meta = checkpoint_paths(SHIPPED_MODEL)
        shutil.copy(weights, ws.models_dir / "v1.safetensors")
        # At the photos' 64 px, so that the tour's fine-tune takes seconds, not minutes.
        (ws.models_dir / "v1.json").write_text(json.dumps({**read_meta(meta), "imgsz": 64}))
        register_model_version(ws, "v1", checkpoint=ws.models_dir / "v1", status="active")
    return env


def run_serve(line: str, clone: Path, env: dict, log: Path) -> None:
    with open(log, "w") as out:
        server = subprocess.Popen(shlex.split(line), cwd=clone, env=env, stdout=out,
                                  stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_http("http://127.0.0.1:8080/", server, log, 60)
        deadline = time.monotonic() + 30
        while "teelab: serving" not in log.read_text() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert "active model: v1\n" in log.read_text(), log.read_text()
    finally:
        stop(server)


def tour(clone: Path, home: Path, logs: Path) -> dict[str, float]:
    env = prepare_tour(clone, home)
    lines = ["teelab --help", *readme_block("## A 10-line tour")]
    assert len(lines) == 11
    seconds = {}
    for line in lines:
        started = time.monotonic()
        if line.startswith("teelab serve"):
            run_serve(line, clone, env, logs / "tour-serve.log")
        else:
            done = subprocess.run(["bash", "-c", line], cwd=clone, env=env, capture_output=True,
                                  text=True, timeout=900)
            assert done.returncode == 0, f"{line}: {done.stderr[-2000:]}"
            assert "teelab: error" not in done.stderr, f"{line}: {done.stderr}"
        seconds[line] = round(time.monotonic() - started, 1)
    # What the tour's lines promise, in the clone's folders.
    assert json.loads((clone / "preds/state.json").read_text())["images"]
    assert (clone / "out/export.json").is_file() and (clone / "out/state.json").is_file()
    assert {"layer", "parts", "state"} <= {p.name for p in (clone / "yolo").iterdir()}
    assert len(list((clone / "piles/images").iterdir())) == 60
    listed = subprocess.run(["teelab", "models", "list", "--workspace", "ws"], cwd=clone, env=env,
                            capture_output=True, text=True)
    assert listed.stdout.startswith("v1") and "\nv2 " in listed.stdout, listed.stdout
    return seconds


def test_readme_commands_work_in_a_fresh_clone(browser, tmp_path):
    clone = tmp_path / "teelab"
    cloned_at = time.monotonic()
    subprocess.run(["git", "clone", "-q", str(REPO), str(clone)], check=True)
    report = make_demo(browser, clone, tmp_path / "make-demo.log")
    report["clone_to_page_s"] = round(time.monotonic() - cloned_at, 1)
    check_demo_reused(clone, tmp_path / "make-demo.log")
    report["load_average_1_5_15"] = os.getloadavg()
    print(f"\nfresh clone -> page with proposals: {report}")
    report["tour_s"] = tour(clone, tmp_path / "home", tmp_path)
    print(f"README tour: {report['tour_s']}")
    if os.environ.get("TEELAB_BENCH"):
        RESULTS.write_text(json.dumps(report, indent=2) + "\n")
