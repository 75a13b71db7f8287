"""Training-run rows: one retrain job each, with its status, live progress and error.

Status: ``queued`` (claimed, its process not started yet), ``running``, ``finished``,
``failed``. At most one run is queued or running: :func:`claim_run` checks that in the
same write transaction that adds the new row (SQLite's ``BEGIN IMMEDIATE``, and a
transaction-scoped advisory lock on PostgreSQL), so two requests never both start one.

A run's process can die without a word (SIGKILL, power cut). A queued or running row
whose process is gone is "stale": :func:`reap_stale_runs` marks it failed with the
reason and rejects the model version it was training. Whether the process lives is read
from ``/proc`` (a zombie counts as dead; the process start time guards against a reused
pid), and where the run lives on another machine, from how old its last heartbeat is.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path

from sqlalchemy import func, select, text
from sqlalchemy.exc import OperationalError

from common.clock import utcnow
from common.errors import TeelabError
from common.status import ImageStatus, RunStatus, VersionStatus
from db.models import Image, ModelVersion, TrainingRun
from labeller.workspace import Workspace

# A queued row whose launcher never gave it a process is stale after this long.
QUEUED_GRACE = timedelta(seconds=120)
# A run on another machine is stale when its heartbeat is this old.
REMOTE_HEARTBEAT_TIMEOUT = timedelta(minutes=15)
_PG_LOCK_KEY = 0x7465656C  # "teel"


class RetrainBusy(TeelabError):
    """A run is already queued or running; ``run`` is that run."""

    def __init__(self, run: RunInfo) -> None:
        self.run = run
        super().__init__(f"a training run is already going (run {run.id}, {run.status}"
                         f"{_where(run)})")


@dataclass(frozen=True)
class RunInfo:
    id: int
    status: str
    progress: dict
    error: str | None
    base_version: str | None
    result_version: str | None
    run_dir: str | None
    pid: int | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None

    @property
    def is_open(self) -> bool:
        return self.status in RunStatus.OPEN

    @property
    def fraction(self) -> float:
        """0..1 through the training steps (1.0 once it finished)."""
        if self.status == RunStatus.FINISHED:
            return 1.0
        steps = self.progress.get("steps") or 0
        return min(1.0, (self.progress.get("step") or 0) / steps) if steps else 0.0

    def folder(self, ws: Workspace) -> Path | None:
        return None if self.run_dir is None else ws.resolve(self.run_dir)

    def to_json(self) -> dict:
        return {"id": self.id, "status": self.status, "progress": self.progress,
                "error": self.error, "base_version": self.base_version,
                "result_version": self.result_version, "run_dir": self.run_dir, "pid": self.pid,
                "created": _iso(self.created_at), "started": _iso(self.started_at),
                "finished": _iso(self.finished_at)}


def run_folder(ws: Workspace, run_id: int) -> Path:
    """Where run ``run_id`` keeps its log, config, training set and checkpoints."""
    return ws.runs_dir / f"run-{run_id}"


def _iso(moment: datetime | None) -> str | None:
    return moment.isoformat(timespec="seconds") if moment else None


def _where(run: RunInfo) -> str:
    phase = run.progress.get("phase")
    return f", {phase}" if phase else ""


def _info(row: TrainingRun, names: dict[int, str]) -> RunInfo:
    return RunInfo(id=row.id, status=row.status, progress=dict(row.progress or {}),
                   error=row.error, base_version=names.get(row.base_version_id),
                   result_version=names.get(row.result_version_id), run_dir=row.run_dir,
                   pid=row.pid, created_at=row.created_at, started_at=row.started_at,
                   finished_at=row.finished_at)


def _names(session) -> dict[int, str]:
    return dict(session.execute(select(ModelVersion.id, ModelVersion.name)).all())


def _version_id(session, name: str | None) -> int | None:
    if name is None:
        return None
    found = session.scalar(select(ModelVersion.id).where(ModelVersion.name == name))
    if found is None:
        raise TeelabError(f"unknown model version {name!r}")
    return found


# -- processes ---------------------------------------------------------------------------
def _proc_stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/PID/stat`` after the command name (state first)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat[stat.rindex(")") + 2:].split()


def process_start_time(pid: int) -> int | None:
    """The kernel's start time of ``pid`` (clock ticks since boot), None where unknown."""
    fields = _proc_stat(pid)
    return int(fields[19]) if fields else None


def this_process() -> dict:
    """What identifies the calling process to :func:`process_alive` later."""
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": pid, "proc_start": process_start_time(pid)}


def process_alive(pid: int | None, host: str | None, proc_start: int | None,
                  heartbeat: datetime | None, now: datetime) -> bool:
    if pid is None:
        return False
    if host and host != socket.gethostname():
        return heartbeat is not None and now - heartbeat < REMOTE_HEARTBEAT_TIMEOUT
    if Path("/proc/self/stat").exists():
        fields = _proc_stat(pid)
        if fields is None or fields[0] in ("Z", "X"):  # a zombie is dead, only not reaped
            return False
        return proc_start is None or int(fields[19]) == proc_start
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process holds the pid: alive, not ours to ask
        return True
    return True


def _stale_reason(row: TrainingRun, now: datetime) -> str | None:
    """Why an open run is dead, or None while its process lives."""
    progress = row.progress or {}
    if row.pid is None:
        if row.status == RunStatus.QUEUED and now - row.created_at < QUEUED_GRACE:
            return None
        return "the launcher stopped before the training process started"
    heartbeat = progress.get("heartbeat")
    beat = datetime.fromisoformat(heartbeat) if heartbeat else None
    if process_alive(row.pid, progress.get("host"), progress.get("proc_start"), beat, now):
        return None
    phase = progress.get("phase") or row.status
    return (f"the training process (pid {row.pid}) died while {phase}, without finishing "
            "(killed, or crashed hard); the active model is unchanged")


# -- the rows ----------------------------------------------------------------------------
def _lock(session) -> None:
    """Serialises claims on PostgreSQL (SQLite writers already serialise)."""
    if session.bind.dialect.name == "postgresql":
        session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _PG_LOCK_KEY})


def _reap(session, now: datetime) -> list[int]:
    reaped = []
    for row in session.scalars(select(TrainingRun).where(TrainingRun.status.in_(RunStatus.OPEN))):
        reason = _stale_reason(row, now)
        if reason is None:
            continue
        row.status, row.error, row.finished_at = RunStatus.FAILED, reason, now
        if row.result_version_id is not None:
            version = session.get(ModelVersion, row.result_version_id)
            if version is not None and version.status == VersionStatus.TRAINING:
                version.status = VersionStatus.REJECTED
                version.meta = {**(version.meta or {}), "reason": reason}
        reaped.append(row.id)
    return reaped


def reap_stale_runs(ws: Workspace, now: datetime | None = None) -> list[int]:
    """Marks open runs whose process is gone as failed; returns their ids. Reads first, so
    the UI may poll it often without taking the write lock while runs are healthy."""
    now = now or utcnow()
    with ws.session() as session:
        open_rows = session.scalars(select(TrainingRun).where(TrainingRun.status.in_(RunStatus.OPEN))).all()
        if not any(_stale_reason(row, now) for row in open_rows):
            return []
    with ws.write() as session:
        _lock(session)
        return _reap(session, now)


def claim_run(ws: Workspace, requested_by: str, base_version: str | None = None,
              process: dict | None = None, progress: dict | None = None) -> RunInfo:
    """Adds a run row, or raises :class:`RetrainBusy` where one is queued or running.

    ``process`` (from :func:`this_process`) makes the row ``running`` at once: the caller
    is the training process. Without it the row is ``queued`` until :func:`start_run`.
    """
    now = utcnow()
    with ws.write() as session:
        _lock(session)
        _reap(session, now)
        names = _names(session)
        busy = session.scalar(select(TrainingRun).where(TrainingRun.status.in_(RunStatus.OPEN))
                              .order_by(TrainingRun.id))
        if busy is not None:
            raise RetrainBusy(_info(busy, names))
        state = {"requested_by": requested_by, "phase": "queued",
                 "reviewed_images": _reviewed_images(session), **(progress or {})}
        row = TrainingRun(status=RunStatus.QUEUED, base_version_id=_version_id(session, base_version),
                          progress=state, created_at=now)
        if process is not None:
            row.status, row.pid, row.started_at = RunStatus.RUNNING, process["pid"], now
            row.progress = {**state, **process, "phase": "starting",
                            "heartbeat": now.isoformat()}
        session.add(row)
        session.flush()
        return _info(row, names)


def set_launched(ws: Workspace, run_id: int, pid: int) -> None:
    """The launcher started the run's process as ``pid`` (it is still ``queued``)."""
    with ws.write() as session:
        row = _row(session, run_id)
        if row.status == RunStatus.QUEUED and row.pid is None:
            row.pid = pid
            row.progress = {**(row.progress or {}), "host": socket.gethostname(),
                            "proc_start": process_start_time(pid)}


def start_run(ws: Workspace, run_id: int) -> RunInfo:
    """The training process takes its queued row: ``running``, with its own pid."""
    now = utcnow()
    with ws.write() as session:
        row = _row(session, run_id)
        if row.status not in RunStatus.OPEN:
            raise TeelabError(f"training run {run_id} is {row.status}, not queued"
                              + (f": {row.error}" if row.error else ""))
        process = this_process()
        row.status, row.pid, row.started_at = RunStatus.RUNNING, process["pid"], now
        row.progress = {**(row.progress or {}), **process, "phase": "starting",
                        "heartbeat": now.isoformat()}
        session.flush()
        return _info(row, _names(session))


def update_run(ws: Workspace, run_id: int, progress: dict | None = None,
               run_dir: str | None = None, base_version: str | None = None,
               result_version: str | None = None, best_effort: bool = False) -> bool:
    """Merges ``progress`` into the row (with a fresh heartbeat) and sets the other fields.

    ``best_effort``: a write that fails because the database is busy or away is skipped
    (returns False): live progress must never stop a run.
    """
    try:
        _update_run(ws, run_id, progress, run_dir, base_version, result_version)
    except OperationalError:
        if not best_effort:
            raise
        return False
    return True


def _update_run(ws: Workspace, run_id: int, progress: dict | None, run_dir: str | None,
                base_version: str | None, result_version: str | None) -> None:
    now = utcnow()
    with ws.write() as session:
        row = _row(session, run_id)
        row.progress = {**(row.progress or {}), **(progress or {}), "heartbeat": now.isoformat()}
        if run_dir is not None:
            row.run_dir = run_dir
        if base_version is not None:
            row.base_version_id = _version_id(session, base_version)
        if result_version is not None:
            row.result_version_id = _version_id(session, result_version)


def finish_run(ws: Workspace, run_id: int, error: str | None = None,
               progress: dict | None = None) -> RunInfo:
    """``finished``, or ``failed`` with ``error``; a version still ``training`` is rejected."""
    now = utcnow()
    with ws.write() as session:
        row = _row(session, run_id)
        row.status = RunStatus.FAILED if error else RunStatus.FINISHED
        row.error, row.finished_at = error, now
        row.progress = {**(row.progress or {}), **(progress or {}),
                        "phase": "failed" if error else "done", "heartbeat": now.isoformat()}
        if error and row.result_version_id is not None:
            version = session.get(ModelVersion, row.result_version_id)
            if version is not None and version.status == VersionStatus.TRAINING:
                version.status = VersionStatus.REJECTED
                version.meta = {**(version.meta or {}), "reason": error}
        session.flush()
        return _info(row, _names(session))


def _row(session, run_id: int) -> TrainingRun:
    row = session.get(TrainingRun, run_id, populate_existing=True)
    if row is None:
        raise TeelabError(f"no training run {run_id}")
    return row


def get_run(ws: Workspace, run_id: int) -> RunInfo:
    with ws.session() as session:
        return _info(_row(session, run_id), _names(session))


def list_runs(ws: Workspace, limit: int = 20) -> list[RunInfo]:
    """The newest runs first."""
    with ws.session() as session:
        names = _names(session)
        rows = session.scalars(select(TrainingRun).order_by(TrainingRun.id.desc()).limit(limit))
        return [_info(r, names) for r in rows]


def latest_run(ws: Workspace, status: str | None = None) -> RunInfo | None:
    with ws.session() as session:
        query = select(TrainingRun).order_by(TrainingRun.id.desc()).limit(1)
        if status is not None:
            query = query.where(TrainingRun.status == status)
        row = session.scalar(query)
        return _info(row, _names(session)) if row else None


def _reviewed_images(session) -> int:
    return session.scalar(select(func.count()).select_from(Image)
                          .where(Image.status == ImageStatus.REVIEWED)) or 0


def reviewed_images(ws: Workspace) -> int:
    """How many images are reviewed now (the schedule counts new ones against a run's)."""
    with ws.session() as session:
        return _reviewed_images(session)
