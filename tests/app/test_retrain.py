"""The retrain loop, for real: a SQLite workspace from ``teelab synth``, a weak starting
model trained for one epoch, and training runs launched as their own processes on CPU.

The training processes get ``OMP_NUM_THREADS=1`` (``RetrainSettings.threads``): on a
shared, loaded CPU one torch thread trains many times faster than two.
"""

import json
import os
import shutil
import signal
import time
from datetime import timedelta
from pathlib import Path

import cv2
import pytest
from safetensors.torch import load_file

from app import retrain
from labeller import edits
from labeller.promotion import allowed_fall
from labeller.records import load_image
from labeller.retrain import settings as retrain_settings
from labeller.versions import active_model_version, get_model_version
from labeller.workspace import Workspace
from model.checkpoint import load_checkpoint
from model.eval.evaluate import evaluate_model
from model.predictor import Predictor
from tests.conftest import run_teelab
from tests.retrain_workspace import build_retrain_workspace

pytestmark = pytest.mark.slow

IMGSZ = 160
TASKS = ["state", "layer"]
N_IMAGES, N_REVIEWED = 60, 40
RUN_TIMEOUT_S = 1500


def settings(**changes) -> retrain_settings.RetrainSettings:
    # The start here is a one-epoch model, not a trained one: it learns in a few CPU minutes
    # with AdamW and its BatchNorm free. The workspace defaults (SGD, frozen BatchNorm) are
    # for fine-tuning a trained model (tests/app/test_retrain_config.py checks they apply).
    base = dict(epochs=1, batch=4, optimizer="adamw", lr=2e-3, freeze_bn=False, workers=0,
                threads=1, nice=0)
    return retrain_settings.RetrainSettings(**{**base, **changes})


def wait_for(ws, run_id: int, until=lambda run: not run.is_open, timeout=RUN_TIMEOUT_S):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        current = retrain.run_status(ws)
        assert current is not None and current.id == run_id
        if until(current):
            return current
        time.sleep(1.0)
    log = (ws.runs_dir / f"run-{run_id}" / "log.txt")
    raise AssertionError(f"run {run_id} timed out; log tail:\n"
                         f"{log.read_text()[-3000:] if log.is_file() else '(none)'}")


def scores(checkpoint: Path, data: Path) -> dict[str, float]:
    """Mask mAP50-95 per task on the val split, computed here, not by the run."""
    predictor = Predictor(str(checkpoint), imgsz=IMGSZ, conf=0.001)
    metrics = evaluate_model(predictor.predict, list(predictor.specs.values()), data,
                             split="val", tasks=TASKS)
    return {t: metrics["tasks"][t]["segm"]["map"] for t in TASKS}


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A closed workspace: 40 reviewed images (imported with their labels), 20 unreviewed
    ones pre-annotated by ``v1``, a weak model trained for one epoch on the reviewed ones."""
    return build_retrain_workspace(tmp_path_factory.mktemp("retrain"), N_IMAGES, N_REVIEWED,
                                   IMGSZ, TASKS)


def open_copy(template: Path, dst: Path) -> Workspace:
    shutil.copytree(template, dst)
    ws = Workspace.open(dst)
    # The copy's checkpoint paths point at the copy (they are stored relative).
    assert get_model_version(ws, "v1").checkpoint_path(ws).parent == ws.models_dir
    return ws


def _human_shapes(ws, image_ids):
    return {i: [(s.id, s.source, s.status) for s in load_image(ws, i).shapes
                if s.source != "model"] for i in image_ids}


@pytest.fixture(scope="module")
def retrained(template, tmp_path_factory):
    """The end-to-end run: 12 epochs from the weak ``v1``; returns (ws, run, seconds)."""
    ws = open_copy(template, tmp_path_factory.mktemp("e2e") / "ws")
    reviewed = [i for i in range(1, N_IMAGES + 1) if load_image(ws, i).status == "reviewed"]
    humans = _human_shapes(ws, reviewed)
    started = time.monotonic()
    run = retrain.request_retrain(ws, "ann", settings(epochs=12))
    done = wait_for(ws, run.id)
    yield ws, done, time.monotonic() - started, reviewed, humans
    ws.close()


def test_end_to_end_the_candidate_beats_the_start_and_is_promoted(retrained):
    ws, run, seconds, reviewed, humans = retrained
    assert run.status == "finished", run.error
    assert (run.base_version, run.result_version) == ("v1", "v2")
    v2 = get_model_version(ws, "v2")
    assert v2.status == "active" and v2.parent == "v1", v2.meta.get("reason")
    assert get_model_version(ws, "v1").status == "candidate"
    assert v2.meta["reason"].startswith("promoted")
    # Scored again here, on the run's frozen val split: the candidate beats the start.
    data = run.folder(ws) / "data"
    start, candidate = scores(ws.models_dir / "v1", data), scores(ws.models_dir / "v2", data)
    assert sum(candidate[t] - start[t] for t in TASKS) > 0, (start, candidate)
    allowed = {t: allowed_fall(0.005, v2.metrics["tasks"][t]["instances"]) for t in TASKS}
    assert all(candidate[t] >= start[t] - allowed[t] for t in TASKS), (start, candidate, allowed)
    assert v2.metrics["tasks"]["state"]["segm"]["map"] == pytest.approx(candidate["state"])
    # Progress reached the row: epochs, steps, losses and an ETA.
    progress = run.progress
    assert (progress["epoch"], progress["epochs"]) == (12, 12)
    assert progress["step"] == progress["steps"] > 12 and progress["eta_s"] == 0.0
    assert set(progress["losses"]) == set(TASKS) and progress["epochs_done"] == 12
    assert progress["training_set"]["splits"]["train"] + \
        progress["training_set"]["splits"]["val"] == N_REVIEWED
    assert (run.folder(ws) / "train" / "metrics.jsonl").is_file()
    # The unreviewed images now hold the new version's proposals; people's labels stayed.
    unreviewed = [i for i in range(1, N_IMAGES + 1) if i not in reviewed]
    assert progress["preannotated"] == len(unreviewed)
    for image_id in unreviewed:
        record = load_image(ws, image_id)
        assert record.model_version == "v2"
        assert {s.model_version for s in record.shapes} <= {"v2"}
    assert _human_shapes(ws, reviewed) == humans
    print(f"\nend to end: run took {seconds:.0f} s; val mask mAP50-95 {start} -> {candidate}")


def test_a_regressing_candidate_is_not_promoted(retrained, tmp_path):
    source, _, _, _, _ = retrained
    ws = open_copy(source.path, tmp_path / "ws")
    run = retrain.request_retrain(ws, "ann", settings(lr=10.0))
    done = wait_for(ws, run.id)
    assert done.status == "finished", done.error
    v3 = get_model_version(ws, done.result_version)
    assert v3.status == "candidate" and active_model_version(ws).name == "v2"
    # The weak start scores a few points, so lr 10 takes off only a few: either a task fell
    # beyond what the split can resolve, or the mean over the tasks went down.
    deltas = [entry["delta"] for entry in v3.meta["gate"]["tasks"].values()]
    assert sum(deltas) < 0, v3.meta["gate"]
    reason = v3.meta["reason"]
    assert ("fell" in reason and "more than the allowed" in reason) or \
        reason.startswith("kept as candidate: no gain on average"), reason
    assert done.progress["promoted"] is False and done.progress["preannotated"] == 0
    listing = run_teelab("models", "list", "--workspace", ws.path)
    assert listing.returncode == 0 and v3.meta["reason"] in listing.stdout
    # A person may still promote it, and roll back to any version.
    args = ["--workspace", ws.path, "--json"]
    promoted = run_teelab("models", "promote", v3.name, "--no-preannotate", *args)
    assert promoted.returncode == 0, promoted.stderr
    assert active_model_version(ws).name == v3.name
    back = run_teelab("models", "promote", "v2", *args)
    assert back.returncode == 0, back.stderr
    assert json.loads(back.stdout)["preannotate"]["unchanged"] == N_IMAGES - N_REVIEWED
    assert active_model_version(ws).name == "v2"
    ws.close()


def test_a_killed_run_is_failed_and_leaves_the_active_model_usable(template, tmp_path):
    ws = open_copy(template, tmp_path / "ws")
    run = retrain.request_retrain(ws, "ann", settings(epochs=4))
    with pytest.raises(retrain.RetrainBusy, match="already going"):
        retrain.request_retrain(ws, "bob", settings())
    # Kill it once it has trained an epoch (so checkpoints are being written).
    running = wait_for(ws, run.id, until=lambda r: (r.progress.get("epochs_done") or 0) >= 1
                       or not r.is_open)
    assert running.is_open and running.status == "running", running.error
    os.kill(running.pid, signal.SIGKILL)
    failed = wait_for(ws, run.id, timeout=60)
    assert failed.status == "failed" and "died while training" in failed.error
    assert get_model_version(ws, "v2").status == "rejected"
    active = active_model_version(ws)
    assert active.name == "v1"
    model, _ = load_checkpoint(active.checkpoint_path(ws))
    image = cv2.imread(str(next((ws.path / "media").iterdir())))
    assert isinstance(Predictor(model, imgsz=IMGSZ).predict(image)[0]["state"], list)
    # No checkpoint under a final name is half-written.
    for weights in [*ws.models_dir.glob("*.safetensors"), *ws.runs_dir.rglob("*.safetensors")]:
        load_file(str(weights))
    # The next trigger starts cleanly and finishes.
    again = retrain.request_retrain(ws, "ann", settings(preannotate=False))
    finished = wait_for(ws, again.id)
    assert finished.status == "finished", finished.error
    assert finished.result_version == "v3"
    ws.close()


def test_the_schedule_triggers_once_after_n_reviews_and_not_again_inside_m_minutes(
        template, tmp_path):
    ws = open_copy(template, tmp_path / "ws")
    retrain_settings.save_settings(ws, settings(every_reviews=N_REVIEWED + 3, min_interval_min=30,
                                       preannotate=False))
    unreviewed = [i for i in range(1, N_IMAGES + 1) if load_image(ws, i).status != "reviewed"]

    def review(count):
        for image_id in [unreviewed.pop(0) for _ in range(count)]:
            edits.mark_reviewed(ws, "ann", image_id, load_image(ws, image_id).version)
    assert retrain.schedule_tick(ws) is None  # 40 of 43
    review(2)
    assert retrain.schedule_tick(ws) is None
    assert retrain_settings.schedule_state(ws).reason == f"{N_REVIEWED + 2} of {N_REVIEWED + 3} newly " \
        "reviewed images"
    review(1)
    first = retrain.schedule_tick(ws)
    assert first is not None and first.progress["requested_by"] == "schedule"
    assert retrain.schedule_tick(ws) is None  # busy
    assert wait_for(ws, first.id).status == "finished"

    # Long enough (50 epochs) that the cancel below lands while it trains: a one-epoch run
    # could finish between the poll that saw it running and the signal (CI, 2026-12-21).
    retrain_settings.save_settings(ws, settings(every_reviews=3, min_interval_min=30, preannotate=False,
                                                epochs=50))
    review(3)
    now = first.created_at
    assert retrain.schedule_tick(ws, now=now + timedelta(minutes=10)) is None
    assert retrain.schedule_tick(ws, now=now + timedelta(minutes=29)) is None
    state = retrain_settings.schedule_state(ws, now=now + timedelta(minutes=29))
    assert state.new_reviews == 3 and "less than 30 minutes ago" in state.reason
    second = retrain.schedule_tick(ws, now=now + timedelta(minutes=31))
    assert second is not None and second.id == first.id + 1
    # Stop it: a cancelled run is failed with its reason, and the active model stays.
    started = wait_for(ws, second.id, until=lambda r: r.status == "running" or not r.is_open)
    assert started.is_open, started.error
    assert retrain.cancel_run(ws) is not None
    cancelled = wait_for(ws, second.id, timeout=300)
    assert cancelled.status == "failed" and "cancelled" in cancelled.error
    assert active_model_version(ws).name in ("v1", "v2")
    ws.close()


def test_two_processes_train_under_torchrun_with_gloo(template, tmp_path):
    ws = open_copy(template, tmp_path / "ws")
    run = retrain.request_retrain(ws, "ann", settings(epochs=2, nproc=2, preannotate=False))
    done = wait_for(ws, run.id)
    assert done.status == "finished", done.error
    log = (done.folder(ws) / "torchrun.log").read_text()
    assert log and "Traceback" not in log
    rows = (done.folder(ws) / "train" / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(row)["epoch"] for row in rows] == [1, 2]
    version = get_model_version(ws, done.result_version)
    assert version.status in ("candidate", "active") and version.parent == "v1"
    assert set(version.metrics["tasks"]) == set(TASKS)
    assert (done.progress["epochs_done"], done.progress["epochs"]) == (2, 2)
    load_checkpoint(version.checkpoint_path(ws))
    ws.close()
