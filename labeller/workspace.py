"""A workspace folder (DESIGN section 7): the store, ``media/``, ``models/`` and ``runs/``.

``Workspace.create`` makes one (its store holding the schema's tasks); ``Workspace.open``
connects to one and upgrades its database to the newest migration, nothing more. The
upkeep an older workspace needs (tasks the schema gained, summaries that older rules
computed) is :func:`labeller.opening.open_workspace`'s, which the commands call.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from functools import cached_property
from pathlib import Path

from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import Session

from common.errors import TeelabError
from db.engine import make_engine, make_sessionmaker, sqlite_url, write_session
from db.migrate import upgrade
from db.models import Image
from labeller import grasp_profile as grasp
from labeller.catalog import Catalog, read_catalog, sync_schema
from labeller.schema import KEYPOINTS, Schema, TaskDef, load_schema
from model.data.dataset_folder import GRASP_TASK

DB_FILE = "teelab.db"
CONFIG_FILE = "workspace.json"
FOLDERS = ("media", "models", "runs")


class Workspace:
    """An open workspace. ``session()`` reads; ``write()`` is one write transaction."""

    def __init__(self, path: Path, db_url: str) -> None:
        self.path = Path(path)
        self.db_url = db_url
        self.engine = make_engine(db_url)
        self.sessions = make_sessionmaker(self.engine)
        self.schema: Schema = load_schema(self.path)
        if GRASP_TASK in self.schema.names:
            raise TeelabError(f"task name {GRASP_TASK!r} is kept for grasp points; rename that task")
        self.grasp_profile = grasp.load_profile(workspace=self.path)
        garment = self.schema.garment_task
        # Grasp points are a store task of kind keypoints, one class per robot action of
        # the grasp profile; they are derived from the model's instances, never trained.
        self.grasp_task = TaskDef(name=GRASP_TASK, type=KEYPOINTS, classes=tuple(self.grasp_profile.names),
                                  parent=garment.name if garment else None)
        upgrade(self.engine)

    @cached_property
    def catalog(self) -> Catalog:
        """The store's task and class ids, read on first use (``create`` and
        :func:`labeller.opening.open_workspace` set it when they write new ones)."""
        with self.session() as session:
            return read_catalog(session)

    def sync_catalog(self, session: Session) -> None:
        """Writes the tasks and classes the schema and the grasp profile gained (in a write
        session) and keeps the grasp task's classes in their stored order."""
        self.catalog = sync_schema(session, self.schema, extra=(self.grasp_task,))
        self.grasp_task = replace(self.grasp_task, classes=self.catalog.class_names(GRASP_TASK))

    # -- opening -------------------------------------------------------------------------
    @classmethod
    def create(cls, path: Path, db_url: str | None = None) -> Workspace:
        path = Path(path)
        if (path / DB_FILE).exists() or (path / CONFIG_FILE).exists():
            raise TeelabError(f"{path} is a workspace already (use open)")
        for folder in FOLDERS:
            (path / folder).mkdir(parents=True, exist_ok=True)
        config = {"db": _without_password(db_url)} if db_url else {}
        _write_private(path / CONFIG_FILE, json.dumps(config, indent=2) + "\n")
        ws = cls(path, db_url or sqlite_url(path / DB_FILE))
        with ws.write() as session:  # a new store starts with the schema's tasks
            ws.sync_catalog(session)
        return ws

    @classmethod
    def open(cls, path: Path, db_url: str | None = None) -> Workspace:
        path = Path(path)
        if not (path / CONFIG_FILE).is_file() and not (path / DB_FILE).is_file():
            raise TeelabError(f"{path}: no teelab workspace here (create one with teelab import)")
        for folder in FOLDERS:
            (path / folder).mkdir(exist_ok=True)
        return cls(path, db_url or _configured_url(path) or sqlite_url(path / DB_FILE))

    @classmethod
    def open_or_create(cls, path: Path, db_url: str | None = None) -> Workspace:
        path = Path(path)
        if (path / CONFIG_FILE).is_file() or (path / DB_FILE).is_file():
            return cls.open(path, db_url)
        return cls.create(path, db_url)

    def close(self) -> None:
        self.engine.dispose()

    def __enter__(self) -> Workspace:
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    # -- access --------------------------------------------------------------------------
    @property
    def media_dir(self) -> Path:
        return self.path / "media"

    @property
    def models_dir(self) -> Path:
        return self.path / "models"

    @property
    def runs_dir(self) -> Path:
        return self.path / "runs"

    def media_path(self, image: Image) -> Path:
        return self.media_dir / image.media_name

    # -- paths the store keeps (checkpoints, run folders) ---------------------------------
    # The one rule, so that a workspace means the same whether it was opened by a relative
    # path, an absolute one or a symlink, from any working directory.
    def to_stored(self, path: str | Path) -> str:
        """``path`` (absolute, or relative to the working directory, as this process names
        it) as the store keeps it: relative to the workspace where it lies inside, else
        absolute."""
        full = Path(path).resolve()
        root = self.path.resolve()
        return full.relative_to(root).as_posix() if full.is_relative_to(root) else str(full)

    def resolve(self, stored: str | Path) -> Path:
        """The file a stored path names: relative ones lie inside the workspace."""
        path = Path(stored)
        return path if path.is_absolute() else self.path / path

    def session(self) -> Session:
        return self.sessions()

    @contextmanager
    def write(self) -> Iterator[Session]:
        with write_session(self.sessions) as session:
            yield session


def _without_password(url: str) -> str:
    """The URL as the workspace keeps it: never with a password (DESIGN section 7). The
    database driver finds it again in ``PGPASSWORD`` or ``~/.pgpass``, or ``TEELAB_DB``
    gives the whole URL."""
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise TeelabError(f"not a database URL: {url.split('@')[-1]!r}") from None
    bare = URL.create(parsed.drivername, parsed.username, None, parsed.host, parsed.port,
                      parsed.database, parsed.query)
    return bare.render_as_string(hide_password=False)


def _write_private(path: Path, text: str) -> None:
    """Writes a workspace file readable by its owner only (mode 0600)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(text)


def _configured_url(path: Path) -> str | None:
    env = os.environ.get("TEELAB_DB")
    if env:
        return env
    config = path / CONFIG_FILE
    if config.is_file():
        try:
            return json.loads(config.read_text(encoding="utf-8")).get("db")
        except json.JSONDecodeError:
            raise TeelabError(f"{config}: malformed JSON") from None
    return None
