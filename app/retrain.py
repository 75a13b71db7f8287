"""The retrain launcher and schedule: what the UI's "Retrain now" button and the server's
timer call. A run is its own process, ``teelab train --workspace W --from-active``, so the
UI never waits on it; the run writes its progress to its training-run row.

    from app import retrain
    run = retrain.request_retrain(ws, user="ann")   # RunInfo, or raises retrain.RetrainBusy
    retrain.run_status(ws)                          # the newest run (dead ones marked failed)
    retrain.schedule_tick(ws)                       # starts a run when the schedule says so

Settings live in ``retrain.json`` in the workspace folder, and the schedule's rule beside
them (:mod:`labeller.retrain.settings`); what a run does is :mod:`labeller.retrain.job`.
This module only starts, watches and stops the processes.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from collections.abc import Callable
from datetime import datetime

from common.errors import TeelabError
from labeller import training_runs as runs
from labeller.retrain.settings import RetrainSettings, load_settings, schedule_state
from labeller.training_runs import RetrainBusy, RunInfo
from labeller.versions import active_model_version
from labeller.workspace import Workspace

__all__ = ["RetrainBusy", "RunInfo", "cancel_run", "request_retrain", "run_status",
           "schedule_tick", "train_command", "RetrainScheduler"]

# Launched processes, so that ``poll()`` reaps them (a dead child is a zombie until then).
_children: dict[int, subprocess.Popen] = {}
_children_lock = threading.Lock()


def train_command(ws: Workspace, run_id: int, settings: RetrainSettings) -> list[str]:
    """The run's process: ``teelab train --workspace W --from-active`` with the settings'
    arguments (the command reads them into the run's config, which it saves once)."""
    command = [sys.executable, "-m", "app.cli", "train", "--workspace", str(ws.path),
               "--from-active", "--run-id", str(run_id), "--epochs", str(settings.epochs),
               "--batch", str(settings.batch), "--optimizer", settings.optimizer,
               "--lr", repr(settings.lr),
               "--workers", str(settings.workers), "--nproc", str(settings.nproc),
               "--promote-threshold", repr(settings.threshold)]
    if settings.imgsz:
        command += ["--imgsz", str(settings.imgsz)]
    if settings.device:
        command += ["--device", settings.device]
    command.append("--freeze-bn" if settings.freeze_bn else "--no-freeze-bn")
    if not settings.preannotate:
        command.append("--no-preannotate")
    return command + list(settings.extra_args)


def _child_env(ws: Workspace, threads: int | None = None) -> dict[str, str]:
    """The environment of a launched process: the store's URL goes in ``TEELAB_DB`` (not
    on the command line, where ``ps`` would show a password)."""
    env = {**os.environ, "TEELAB_DB": ws.db_url}
    if threads:
        env["OMP_NUM_THREADS"] = str(threads)
    return env


# -- runs --------------------------------------------------------------------------------
def request_retrain(ws: Workspace, user: str, settings: RetrainSettings | None = None,
                    reason: str = "requested") -> RunInfo:
    """Starts a retrain run in its own process; raises :class:`RetrainBusy` where one is
    already going, or TeelabError where there is no active model to fine-tune."""
    settings = settings or load_settings(ws)
    _reap_children()
    active = active_model_version(ws)
    if active is None:
        raise TeelabError("no active model version to fine-tune: register or promote one first")
    run = runs.claim_run(ws, requested_by=user, base_version=active.name,
                         progress={"trigger": reason})
    folder = runs.run_folder(ws, run.id)
    folder.mkdir(parents=True, exist_ok=True)
    env = _child_env(ws, settings.threads)
    nice = settings.nice
    try:
        with open(folder / "log.txt", "ab") as log:
            child = subprocess.Popen(
                train_command(ws, run.id, settings), stdout=log, stderr=subprocess.STDOUT, env=env,
                stdin=subprocess.DEVNULL, start_new_session=True,
                preexec_fn=(lambda: os.nice(nice)) if nice else None)
    except OSError as exc:
        runs.finish_run(ws, run.id, error=f"could not start the training process: {exc}")
        raise TeelabError(f"could not start the training process: {exc}") from None
    with _children_lock:
        _children[child.pid] = child
    runs.set_launched(ws, run.id, child.pid)
    return runs.get_run(ws, run.id)


def _reap_children() -> None:
    with _children_lock:
        for pid, child in list(_children.items()):
            if child.poll() is not None:
                del _children[pid]


def run_status(ws: Workspace) -> RunInfo | None:
    """The newest run, after marking runs whose process died as failed."""
    _reap_children()
    runs.reap_stale_runs(ws)
    return runs.latest_run(ws)


def cancel_run(ws: Workspace) -> RunInfo | None:
    """Asks the open run (if any, on this machine) to stop; it marks itself failed."""
    import signal

    current = run_status(ws)
    if current is None or not current.is_open or current.pid is None:
        return None
    try:
        os.kill(current.pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    return current


# -- the schedule ------------------------------------------------------------------------
def schedule_tick(ws: Workspace, now: datetime | None = None) -> RunInfo | None:
    """Starts a run where the schedule is due; returns it, or None."""
    settings = load_settings(ws)
    _reap_children()
    runs.reap_stale_runs(ws)
    current = schedule_state(ws, settings, now)
    if not current.due:
        return None
    try:
        return request_retrain(ws, user="schedule", settings=settings, reason=current.reason)
    except RetrainBusy:
        return None


class RetrainScheduler:
    """A daemon thread for the server: ticks the schedule every ``period_s`` seconds and
    calls ``on_change(run)`` whenever the newest run appears or changes status (for the
    UI's notifications). ``stop()`` ends it."""

    def __init__(self, ws: Workspace, period_s: float = 30.0,
                 on_change: Callable[[RunInfo], None] | None = None) -> None:
        self.ws, self.period_s, self.on_change = ws, period_s, on_change
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="retrain-scheduler", daemon=True)
        self._seen: tuple[int, str] | None = None

    def start(self) -> RetrainScheduler:
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                schedule_tick(self.ws)
                current = run_status(self.ws)
                key = (current.id, current.status) if current else None
                if current is not None and key != self._seen and self.on_change:
                    self.on_change(current)
                self._seen = key
            except TeelabError as exc:
                sys.stderr.write(f"teelab: retrain schedule: {exc}\n")
            self._stop.wait(self.period_s)
