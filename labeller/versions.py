"""Model versions known to a workspace: register, list, look up and promote."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

from sqlalchemy import select, update

from common.clock import utcnow
from common.errors import TeelabError
from common.status import VersionStatus
from db.models import ModelVersion
from labeller.workspace import Workspace


@dataclass(frozen=True)
class VersionRecord:
    id: int
    name: str
    checkpoint: str | None
    parent: str | None
    status: str
    metrics: dict
    meta: dict
    created_at: datetime

    def checkpoint_path(self, ws: Workspace) -> Path | None:
        return None if self.checkpoint is None else ws.resolve(self.checkpoint)


def _record(row: ModelVersion, names: dict[int, str]) -> VersionRecord:
    return VersionRecord(id=row.id, name=row.name, checkpoint=row.checkpoint,
                         parent=names.get(row.parent_id), status=row.status,
                         metrics=dict(row.metrics or {}), meta=dict(row.meta or {}),
                         created_at=row.created_at)


def register_model_version(ws: Workspace, name: str, checkpoint: str | Path | None = None,
                           parent: str | None = None, status: str = VersionStatus.CANDIDATE,
                           metrics: dict | None = None, meta: dict | None = None) -> VersionRecord:
    """Adds a version; ``checkpoint`` is stored relative to the workspace where it lies inside."""
    if status not in VersionStatus.ALL:
        raise TeelabError(f"model status must be one of {', '.join(VersionStatus.ALL)}, got {status!r}")
    if checkpoint is not None:
        checkpoint = ws.to_stored(checkpoint)
    with ws.write() as session:
        if session.scalar(select(ModelVersion.id).where(ModelVersion.name == name)):
            raise TeelabError(f"model version {name!r} exists already")
        parent_id = None
        if parent is not None:
            parent_id = session.scalar(select(ModelVersion.id).where(ModelVersion.name == parent))
            if parent_id is None:
                raise TeelabError(f"unknown parent model version {parent!r}")
        if status == VersionStatus.ACTIVE:
            session.execute(update(ModelVersion).where(ModelVersion.status == VersionStatus.ACTIVE)
                            .values(status=VersionStatus.CANDIDATE))
        row = ModelVersion(name=name, checkpoint=checkpoint, parent_id=parent_id, status=status,
                           metrics=metrics or {}, meta=meta or {}, created_at=utcnow())
        session.add(row)
        session.flush()
        return _record(row, {parent_id: parent} if parent_id else {})


def list_model_versions(ws: Workspace) -> list[VersionRecord]:
    with ws.session() as session:
        rows = session.scalars(select(ModelVersion).order_by(ModelVersion.id)).all()
        names = {r.id: r.name for r in rows}
        return [_record(r, names) for r in rows]


def get_model_version(ws: Workspace, name: str) -> VersionRecord:
    for record in list_model_versions(ws):
        if record.name == name:
            return record
    raise TeelabError(f"unknown model version {name!r}")


def active_model_version(ws: Workspace) -> VersionRecord | None:
    return next((r for r in list_model_versions(ws) if r.status == VersionStatus.ACTIVE), None)


def promote(ws: Workspace, name: str) -> VersionRecord:
    """Makes ``name`` the active version; the one active before becomes a candidate."""
    with ws.write() as session:
        row = session.scalar(select(ModelVersion).where(ModelVersion.name == name))
        if row is None:
            raise TeelabError(f"unknown model version {name!r}")
        session.execute(update(ModelVersion).where(ModelVersion.status == VersionStatus.ACTIVE,
                                                   ModelVersion.id != row.id)
                        .values(status=VersionStatus.CANDIDATE))
        row.status = VersionStatus.ACTIVE
    return get_model_version(ws, name)


def update_model_version(ws: Workspace, name: str, *, status: str | None = None,
                         checkpoint: str | Path | None = None, metrics: dict | None = None,
                         meta: dict | None = None) -> VersionRecord:
    """Sets a version's status, checkpoint or metrics, and merges ``meta`` into its meta.
    Making one ``active`` goes through :func:`promote`."""
    if status is not None and status not in VersionStatus.ALL:
        raise TeelabError(f"model status must be one of {', '.join(VersionStatus.ALL)}, got {status!r}")
    if status == VersionStatus.ACTIVE:
        raise TeelabError("use promote() to make a version active")
    with ws.write() as session:
        row = session.scalar(select(ModelVersion).where(ModelVersion.name == name))
        if row is None:
            raise TeelabError(f"unknown model version {name!r}")
        if status is not None:
            row.status = status
        if checkpoint is not None:
            row.checkpoint = ws.to_stored(checkpoint)
        if metrics is not None:
            row.metrics = metrics
        if meta:
            row.meta = {**(row.meta or {}), **meta}
    return get_model_version(ws, name)
