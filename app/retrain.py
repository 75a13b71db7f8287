"""The retrain launcher and schedule: what the UI's "Retrain now" button and the server's
timer call. A run is its own process, ``teelab train --workspace W --from-active``, so the
UI never waits on it; the run writes its progress to its training-run row.

    from app import retrain
    run = retrain.request_retrain(ws, user="ann")   # RunInfo, or raises retrain.RetrainBusy
    retrain.run_status(ws)                          # the newest run (dead ones marked failed)
    retrain.schedule_tick(ws)                       # starts a run when the schedule says so
    retrain.promote_version(ws, "v3")               # promote/roll back, then pre-annotate

Settings live in ``retrain.json`` in the workspace folder (:class:`RetrainSettings`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from datetime import datetime, timedelta

from common.clock import utcnow
from common.errors import TeelabError
from common.files import write_json_atomic
from labeller import training_runs as runs
from labeller.promotion import DEFAULT_THRESHOLD
from labeller.training_runs import RetrainBusy, RunInfo
from labeller.versions import VersionRecord, active_model_version, promote
from labeller.workspace import Workspace

__all__ = ["RetrainBusy", "RetrainSettings", "RunInfo", "ScheduleState", "cancel_run",
           "load_settings", "promote_version", "request_retrain", "run_status",
           "save_settings", "schedule_state", "schedule_tick", "RetrainScheduler"]

SETTINGS_FILE = "retrain.json"
# Launched processes, so that ``poll()`` reaps them (a dead child is a zombie until then).
_children: dict[int, subprocess.Popen] = {}
_children_lock = threading.Lock()


@dataclass
class RetrainSettings:
    """Per-workspace retrain settings (``retrain.json``); every key is optional there."""

    schedule: bool = True            # retrain on its own when enough new reviews came in
    every_reviews: int = 50          # N: newly reviewed images since the last finished run
    min_interval_min: float = 30.0   # M: at most one scheduled run per this many minutes
    threshold: float = DEFAULT_THRESHOLD  # the largest mask mAP50-95 drop that still promotes
    epochs: int = 30
    batch: int = 16
    imgsz: int | None = None         # None: the active model's
    lr: float = 1e-3
    workers: int = 2
    nproc: int = 1                   # > 1: under torchrun
    device: str | None = None        # None: CUDA when present, else CPU
    threads: int | None = None       # OMP_NUM_THREADS of the run (None: torch's default)
    nice: int = 10                   # the run yields the CPU to the UI
    preannotate: bool = True         # pre-annotate the queue after a promotion
    extra_args: list[str] = field(default_factory=list)

    def command(self, ws: Workspace, run_id: int) -> list[str]:
        command = [sys.executable, "-m", "app.cli", "train", "--workspace", str(ws.path),
                   "--from-active", "--run-id", str(run_id), "--epochs", str(self.epochs),
                   "--batch", str(self.batch), "--lr", repr(self.lr),
                   "--workers", str(self.workers), "--nproc", str(self.nproc),
                   "--promote-threshold", repr(self.threshold)]
        if self.imgsz:
            command += ["--imgsz", str(self.imgsz)]
        if self.device:
            command += ["--device", self.device]
        if not self.preannotate:
            command.append("--no-preannotate")
        return command + list(self.extra_args)


def _child_env(ws: Workspace, threads: int | None = None) -> dict[str, str]:
    """The environment of a launched process: the store's URL goes in ``TEELAB_DB`` (not
    on the command line, where ``ps`` would show a password)."""
    env = {**os.environ, "TEELAB_DB": ws.db_url}
    if threads:
        env["OMP_NUM_THREADS"] = str(threads)
    return env


def load_settings(ws: Workspace) -> RetrainSettings:
    path = ws.path / SETTINGS_FILE
    if not path.is_file():
        return RetrainSettings()
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError:
        raise TeelabError(f"{path}: malformed JSON") from None
    known = {f.name for f in fields(RetrainSettings)}
    unknown = sorted(set(stored) - known)
    if unknown:
        raise TeelabError(f"{path}: unknown setting {', '.join(unknown)} "
                          f"(known: {', '.join(sorted(known))})")
    return RetrainSettings(**stored)


def save_settings(ws: Workspace, settings: RetrainSettings) -> None:
    if settings.every_reviews < 1 or settings.min_interval_min < 0:
        raise TeelabError("every_reviews must be at least 1 and min_interval_min at least 0")
    if not 0 <= settings.threshold < 1:
        raise TeelabError(f"threshold is a fraction in 0..1, got {settings.threshold}")
    write_json_atomic(ws.path / SETTINGS_FILE, asdict(settings))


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
    folder = ws.runs_dir / f"run-{run.id}"
    folder.mkdir(parents=True, exist_ok=True)
    env = _child_env(ws, settings.threads)
    nice = settings.nice
    try:
        with open(folder / "log.txt", "ab") as log:
            child = subprocess.Popen(
                settings.command(ws, run.id), stdout=log, stderr=subprocess.STDOUT, env=env,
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


def promote_version(ws: Workspace, name: str, preannotate: bool = True) -> VersionRecord:
    """Makes ``name`` active (a promotion or a roll-back) and, in the background,
    pre-annotates the unreviewed images with it. Human labels are never touched."""
    record = promote(ws, name)
    if preannotate:
        command = [sys.executable, "-m", "app.cli", "models", "preannotate", name,
                   "--workspace", str(ws.path)]
        with open(ws.runs_dir / f"preannotate-{name}.log", "ab") as log:
            child = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                     env=_child_env(ws), stdin=subprocess.DEVNULL,
                                     start_new_session=True)
        with _children_lock:
            _children[child.pid] = child
    return record


# -- the schedule ------------------------------------------------------------------------
@dataclass(frozen=True)
class ScheduleState:
    due: bool
    reason: str
    new_reviews: int
    every_reviews: int
    next_allowed: datetime | None   # naive UTC; None when nothing holds it back in time

    def to_json(self) -> dict:
        return {"due": self.due, "reason": self.reason, "new_reviews": self.new_reviews,
                "every_reviews": self.every_reviews,
                "next_allowed": self.next_allowed.isoformat(timespec="seconds")
                if self.next_allowed else None}


def schedule_state(ws: Workspace, settings: RetrainSettings | None = None,
                   now: datetime | None = None) -> ScheduleState:
    """Whether the schedule wants a run ``now`` (naive UTC, default the clock)."""
    settings = settings or load_settings(ws)
    now = now or utcnow()
    last_finished = runs.latest_run(ws, status="finished")
    since = (last_finished.progress.get("reviewed_images", 0) if last_finished else 0)
    new_reviews = max(0, runs.reviewed_images(ws) - since)
    last = runs.latest_run(ws)
    next_allowed = (last.created_at + timedelta(minutes=settings.min_interval_min)
                    if last else None)

    def state(due: bool, reason: str) -> ScheduleState:
        return ScheduleState(due, reason, new_reviews, settings.every_reviews, next_allowed)
    if not settings.schedule:
        return state(False, "the schedule is off")
    if active_model_version(ws) is None:
        return state(False, "no active model version to fine-tune")
    if last is not None and last.is_open:
        return state(False, f"run {last.id} is {last.status}")
    if new_reviews < settings.every_reviews:
        return state(False, f"{new_reviews} of {settings.every_reviews} newly reviewed images")
    if next_allowed is not None and now < next_allowed:
        return state(False, f"the last run started less than {settings.min_interval_min:g} "
                            "minutes ago")
    return state(True, f"{new_reviews} newly reviewed images")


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
