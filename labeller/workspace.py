"""A workspace folder (DESIGN section 7): the store, ``media/``, ``models/`` and ``runs/``.

``Workspace.create`` makes one; ``Workspace.open`` opens one, upgrades its database to the
newest migration, adds tasks that the schema gained, and recomputes per-image summaries
that an older version of teelab left behind.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.engine import URL, make_url
from sqlalchemy.exc import ArgumentError
from sqlalchemy.orm import Session

from common.errors import TeelabError
from db.engine import make_engine, make_sessionmaker, sqlite_url, write_session
from db.migrate import upgrade
from db.models import Image, Task, TaskClass
from labeller.schema import Schema, load_schema

DB_FILE = "teelab.db"
CONFIG_FILE = "workspace.json"
FOLDERS = ("media", "models", "runs")


@dataclass(frozen=True)
class Catalog:
    """Task and class ids of the store, read once when the workspace opens."""

    task_ids: dict[str, int]
    task_names: dict[int, str]
    class_ids: dict[tuple[str, str], int]      # (task, class name) -> class id
    class_by_index: dict[tuple[str, int], int]  # (task, 0-based index) -> class id
    classes: dict[int, tuple[str, str, int]]    # class id -> (task, name, index)

    def class_id(self, task: str, name: str) -> int:
        try:
            return self.class_ids[(task, name)]
        except KeyError:
            known = [n for (t, n) in self.class_ids if t == task]
            raise TeelabError(f"unknown class {name!r} for task {task}; known: "
                              f"{', '.join(known)}") from None

    def class_name(self, class_id: int) -> str:
        return self.classes[class_id][1]


class Workspace:
    """An open workspace. ``session()`` reads; ``write()`` is one write transaction."""

    def __init__(self, path: Path, db_url: str) -> None:
        self.path = Path(path)
        self.db_url = db_url
        self.engine = make_engine(db_url)
        self.sessions = make_sessionmaker(self.engine)
        self.schema: Schema = load_schema(self.path)
        upgrade(self.engine)
        self.catalog = self._sync_schema()
        self._refresh_old_summaries()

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
        return cls(path, db_url or sqlite_url(path / DB_FILE))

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

    # -- set-up --------------------------------------------------------------------------
    def _sync_schema(self) -> Catalog:
        with self.write() as session:
            tasks = {t.name: t for t in session.scalars(select(Task))}
            for position, spec in enumerate(self.schema.tasks):
                task = tasks.get(spec.name)
                if task is None:
                    task = Task(name=spec.name, type=spec.type, shapes=spec.shapes,
                                parent_task=spec.parent, excludes=list(spec.excludes),
                                position=position)
                    session.add(task)
                    tasks[spec.name] = task
                stored = [c.name for c in task.classes]
                if tuple(stored) != spec.classes[:len(stored)]:
                    raise TeelabError(f"task {spec.name}: the store has classes "
                                      f"{', '.join(stored)}; the schema may only add classes "
                                      "after them")
                for index in range(len(stored), len(spec.classes)):
                    task.classes.append(TaskClass(index=index, name=spec.classes[index]))
            session.flush()
            rows = session.execute(select(Task.id, Task.name).order_by(Task.position, Task.id)).all()
            class_rows = session.execute(
                select(TaskClass.id, Task.name, TaskClass.name, TaskClass.index)
                .join(Task, Task.id == TaskClass.task_id)).all()
        return Catalog(
            task_ids={name: tid for tid, name in rows},
            task_names={tid: name for tid, name in rows},
            class_ids={(task, name): cid for cid, task, name, _ in class_rows},
            class_by_index={(task, index): cid for cid, task, _, index in class_rows},
            classes={cid: (task, name, index) for cid, task, name, index in class_rows})

    def _refresh_old_summaries(self) -> None:
        from labeller.summary import SUMMARY_VERSION, refresh_summaries

        with self.session() as session:
            stale = list(session.scalars(select(Image.id).where(
                Image.summary_version < SUMMARY_VERSION)))
        if stale:
            refresh_summaries(self, stale)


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
