"""``teelab train --workspace``, ``teelab models`` and the launcher on bad input: one
clear line, exit 2, and a failed run says why."""

import json
import shutil

import pytest

from app import retrain
from common.errors import TeelabError
from labeller import training_runs as runs
from labeller.importer import import_source
from labeller.retrain import settings as retrain_settings
from labeller.versions import register_model_version
from labeller.workspace import Workspace
from model.checkpoint import save_checkpoint
from model.net.build import build_model
from model.net.tasks import TaskSpec
from tests.conftest import teelab_here
from tests.store_datasets import make_dataset


@pytest.fixture
def ws(tmp_path):
    with Workspace.create(tmp_path / "ws") as workspace:
        yield workspace


def _tiny_active_model(ws):
    spec = TaskSpec(name="state", type="segment", classes=tuple(ws.schema.task("state").classes))
    save_checkpoint(build_model([spec]), ws.models_dir / "v1", {"imgsz": 64})
    register_model_version(ws, "v1", checkpoint=(ws.models_dir / "v1").resolve(),
                           status="active")


def test_bad_workspace_arguments_are_one_line(capsys, tmp_path, ws):
    code, _, err = teelab_here(capsys, "train", "--workspace", tmp_path / "nope", "--from-active")
    assert code == 2 and err.strip().endswith("no teelab workspace here (create one with "
                                              "teelab import)")
    code, _, err = teelab_here(capsys, "train", "--workspace", ws.path, "--from-active")
    assert code == 2 and "has no active model version yet" in err and len(err.splitlines()) == 1
    assert runs.list_runs(ws) == []  # refused before a run row was made
    code, _, err = teelab_here(capsys, "train", "--data", tmp_path, "--from-active")
    assert code == 2 and "--from-active needs --workspace" in err
    code, _, err = teelab_here(capsys, "train", "--workspace", ws.path, "--promote-threshold", "2")
    assert code == 2 and "must lie in 0..1" in err


def test_a_run_that_cannot_train_is_failed_with_the_reason(capsys, tmp_path, ws):
    _tiny_active_model(ws)
    src = make_dataset(tmp_path / "src", n=2)
    shutil.copytree(src / "images", tmp_path / "plain")
    import_source(ws, tmp_path / "plain")
    code, _, err = teelab_here(capsys, "train", "--workspace", ws.path, "--from-active")
    assert code == 2 and "no reviewed images for state yet" in err
    (run,) = runs.list_runs(ws)
    assert run.status == "failed" and "no reviewed images" in run.error
    code, out, _ = teelab_here(capsys, "models", "runs", "--workspace", ws.path)
    assert code == 0 and "failed" in out and "no reviewed images" in out
    # The launcher's guard is free again: the failed run does not block the next one.
    assert runs.claim_run(ws, "ann").status == "queued"


def test_models_schedule_sets_and_shows_the_workspace_settings(capsys, ws):
    code, out, _ = teelab_here(capsys, "models", "schedule", "--workspace", ws.path, "--json")
    assert code == 0
    shown = json.loads(out)
    assert (shown["every_reviews"], shown["min_interval_min"], shown["schedule"]) == (50, 30, True)
    assert shown["state"]["reason"] == "no active model version to fine-tune"
    code, out, _ = teelab_here(capsys, "models", "schedule", "--workspace", ws.path,
                               "--every", 7, "--interval", 5, "--off")
    assert code == 0 and "schedule off: retrain after 7 newly reviewed images" in out
    stored = json.loads((ws.path / "retrain.json").read_text())
    assert (stored["every_reviews"], stored["min_interval_min"], stored["schedule"]) == \
        (7, 5.0, False)
    code, _, err = teelab_here(capsys, "models", "schedule", "--workspace", ws.path, "--every", 0)
    assert code == 2 and "must be a positive integer" in err
    (ws.path / "retrain.json").write_text('{"every": 3}')
    code, _, err = teelab_here(capsys, "models", "schedule", "--workspace", ws.path)
    assert code == 2 and "unknown setting every" in err
    # The file is anyone's to edit: a wrong value is one line, not a run that breaks later.
    for stored, problem in [('{"freeze_bn": "no"}', "freeze_bn is true or false, got 'no'"),
                            ('{"optimizer": "adam"}', "optimizer is adamw or sgd"),
                            ('{"lr": "fast"}', "lr must be a number, got 'fast'"),
                            ('{"lr": 0}', "lr must be positive"),
                            ('[1, 2]', "expected a JSON object of settings")]:
        (ws.path / "retrain.json").write_text(stored)
        code, _, err = teelab_here(capsys, "models", "schedule", "--workspace", ws.path)
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and problem in lines[0], (stored, err)


def test_the_launcher_needs_an_active_model_and_names_a_busy_run(ws):
    with pytest.raises(TeelabError, match="no active model version to fine-tune"):
        retrain.request_retrain(ws, "ann")
    assert retrain.run_status(ws) is None
    _tiny_active_model(ws)
    holder = runs.claim_run(ws, "bob", process=runs.this_process())
    with pytest.raises(retrain.RetrainBusy, match=f"already going \\(run {holder.id}, running"):
        retrain.request_retrain(ws, "ann")
    assert retrain.schedule_tick(ws) is None
    assert retrain_settings.schedule_state(ws).reason == f"run {holder.id} is running"


def test_models_promote_refuses_a_version_without_a_checkpoint_before_changing_anything(
        capsys, tmp_path, ws):
    _tiny_active_model(ws)
    register_model_version(ws, "v2", parent="v1")
    src = make_dataset(tmp_path / "src", n=1)
    shutil.copytree(src / "images", tmp_path / "plain")
    import_source(ws, tmp_path / "plain")
    code, _, err = teelab_here(capsys, "models", "promote", "v2", "--workspace", ws.path)
    assert code == 2 and "has no checkpoint to pre-annotate with" in err
    code, out, _ = teelab_here(capsys, "models", "list", "--workspace", ws.path, "--json")
    assert [(v["name"], v["status"]) for v in json.loads(out)["versions"]] == \
        [("v1", "active"), ("v2", "candidate")]
    code, _, _ = teelab_here(capsys, "models", "promote", "v2", "--no-preannotate",
                             "--workspace", ws.path)
    assert code == 0


def test_a_published_checkpoint_is_whole_under_its_final_name(ws):
    from labeller.retrain.publish import next_version_name
    from model.checkpoint import copy_checkpoint, load_checkpoint

    _tiny_active_model(ws)
    assert next_version_name(ws) == "v2"
    target = ws.models_dir / "v2"
    copy_checkpoint(ws.models_dir / "v1", target, {"parent": "v1", "version": "v2"})
    assert sorted(p.name for p in ws.models_dir.iterdir()) == \
        ["v1.json", "v1.safetensors", "v2.json", "v2.safetensors"]  # no temporary left
    model, meta = load_checkpoint(target)
    assert (meta["parent"], meta["version"], meta["imgsz"]) == ("v1", "v2", 64)
    assert (ws.models_dir / "v2.safetensors").read_bytes() == \
        (ws.models_dir / "v1.safetensors").read_bytes()


def test_the_server_thread_reports_each_run_status_change(ws):
    import queue

    _tiny_active_model(ws)
    retrain_settings.save_settings(ws, retrain_settings.RetrainSettings(schedule=False))
    seen: queue.Queue = queue.Queue()
    scheduler = retrain.RetrainScheduler(ws, period_s=0.05, on_change=seen.put).start()
    try:
        run = runs.claim_run(ws, "ann", process=runs.this_process())
        started = seen.get(timeout=20)
        assert (started.id, started.status) == (run.id, "running")
        runs.finish_run(ws, run.id)
        assert seen.get(timeout=20).status == "finished"
    finally:
        scheduler.stop()
    assert seen.empty()  # nothing new: no repeat notifications


@pytest.mark.parametrize("wrapped", [False, True])
def test_a_cancel_is_recorded_as_cancelled_even_inside_a_class_body(capsys, monkeypatch, ws,
                                                                  wrapped):
    """SIGTERM is Ctrl-C; one that lands while a lazy import builds a class reaches the job
    as RuntimeError("Error calling __set_name__ ...") from KeyboardInterrupt on Python 3.11."""
    from labeller.retrain import job

    def stopped(_self):
        if not wrapped:
            raise KeyboardInterrupt
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as interrupt:
            raise RuntimeError("Error calling __set_name__ on 'Field'") from interrupt

    _tiny_active_model(ws)
    monkeypatch.setattr(job.RetrainJob, "run", stopped)
    code, _, err = teelab_here(capsys, "train", "--workspace", ws.path, "--from-active")
    (run,) = runs.list_runs(ws)
    assert code == 130 and err.strip().endswith("interrupted"), err
    assert run.status == "failed" and run.error == job.CANCELLED
