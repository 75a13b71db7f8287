"""Training-run rows: one open run at a time, and a run whose process died is marked
failed with the reason (on SQLite and PostgreSQL)."""

import subprocess
import sys
import threading
import time
from datetime import timedelta

import pytest

from common.clock import utcnow
from labeller import training_runs as runs
from labeller.versions import get_model_version, register_model_version
from tests.store_support import db_url, workspace  # noqa: F401


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_second_claim_says_a_run_is_going(workspace):  # noqa: F811
    first = runs.claim_run(workspace, "ann", process=runs.this_process())
    assert (first.status, first.pid) == ("running", runs.this_process()["pid"])
    with pytest.raises(runs.RetrainBusy, match="a training run is already going") as caught:
        runs.claim_run(workspace, "bob")
    assert caught.value.run.id == first.id
    runs.finish_run(workspace, first.id)
    second = runs.claim_run(workspace, "bob")
    assert second.status == "queued" and second.progress["requested_by"] == "bob"


def test_a_dead_process_is_marked_failed_and_its_version_rejected(workspace):  # noqa: F811
    register_model_version(workspace, "v1", status="active")
    register_model_version(workspace, "v2", parent="v1", status="training")
    run = runs.claim_run(workspace, "ann", base_version="v1")
    runs.set_launched(workspace, run.id, _dead_pid())
    runs.update_run(workspace, run.id, {"phase": "training", "epoch": 2}, result_version="v2")
    fresh = runs.claim_run(workspace, "ann")  # the dead run does not block the next
    old = runs.get_run(workspace, run.id)
    assert old.status == "failed" and old.finished_at is not None
    assert "died while training" in old.error and "active model is unchanged" in old.error
    assert get_model_version(workspace, "v2").status == "rejected"
    assert get_model_version(workspace, "v1").status == "active"
    assert fresh.status == "queued"


def test_a_zombie_or_a_reused_pid_counts_as_dead():
    zombie = subprocess.Popen([sys.executable, "-c", "pass"])
    deadline = time.monotonic() + 30
    while runs.process_start_time(zombie.pid) is not None and \
            runs._proc_stat(zombie.pid)[0] != "Z" and time.monotonic() < deadline:
        time.sleep(0.05)
    now = utcnow()
    assert not runs.process_alive(zombie.pid, None, None, None, now)  # exited, not reaped
    zombie.wait()
    me = runs.this_process()
    assert runs.process_alive(me["pid"], me["host"], me["proc_start"], None, now)
    assert not runs.process_alive(me["pid"], me["host"], me["proc_start"] + 1, None, now)
    # On another machine only the heartbeat can tell.
    assert runs.process_alive(1, "elsewhere", None, now - timedelta(minutes=1), now)
    assert not runs.process_alive(1, "elsewhere", None, now - timedelta(hours=1), now)


def test_a_queued_run_without_a_process_expires(workspace):  # noqa: F811
    run = runs.claim_run(workspace, "ann")
    assert runs.reap_stale_runs(workspace) == []
    later = utcnow() + runs.QUEUED_GRACE + timedelta(seconds=1)
    assert runs.reap_stale_runs(workspace, now=later) == [run.id]
    assert "launcher stopped" in runs.get_run(workspace, run.id).error


def test_concurrent_claims_start_exactly_one(workspace):  # noqa: F811
    barrier, results = threading.Barrier(4), []

    def claim(user):
        barrier.wait()
        try:
            results.append(runs.claim_run(workspace, user, process=runs.this_process()).id)
        except runs.RetrainBusy:
            results.append("busy")
    threads = [threading.Thread(target=claim, args=(f"u{k}",)) for k in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sorted(map(str, results)).count("busy") == 3
    assert [r.status for r in runs.list_runs(workspace)] == ["running"]


def test_finishing_records_status_progress_and_error(workspace):  # noqa: F811
    register_model_version(workspace, "v1", status="active")
    register_model_version(workspace, "v2", parent="v1", status="training")
    run = runs.claim_run(workspace, "ann", process=runs.this_process())
    runs.update_run(workspace, run.id, {"epoch": 1, "loss": 3.5}, run_dir="runs/run-1",
                    result_version="v2")
    done = runs.finish_run(workspace, run.id, error="the loss became nan at step 3")
    assert (done.status, done.result_version, done.run_dir) == ("failed", "v2", "runs/run-1")
    assert done.progress["epoch"] == 1 and done.progress["phase"] == "failed"
    assert get_model_version(workspace, "v2").meta["reason"] == "the loss became nan at step 3"
    assert runs.latest_run(workspace, status="finished") is None
    assert runs.latest_run(workspace).id == run.id
