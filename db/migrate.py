"""Runs the Alembic migrations in ``db/migrations`` from code, with no alembic.ini.

Every ``Workspace.open`` calls :func:`upgrade`. Importing Alembic (with mako and pygments)
costs more CPU than the rest of ``teelab models list``, so :func:`upgrade` first compares
the stored revision with the newest script's, read from the scripts' text, and only
imports Alembic when the store is behind.
"""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

from sqlalchemy import Engine, inspect, text

from db.engine import WRITE_OPTIONS

if TYPE_CHECKING:
    from alembic.config import Config

MIGRATIONS = Path(__file__).resolve().parent / "migrations"
# Alembic's default; db/migrations/env.py does not change it.
VERSION_TABLE = "alembic_version"


def alembic_config() -> Config:
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    return config


def _script_revisions(script: Path) -> tuple[str, str | None]:
    """``revision`` and ``down_revision`` of one migration script, read without running it."""
    values: dict[str, str | None] = {}
    for node in ast.parse(script.read_text()).body:
        if isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                if isinstance(target, ast.Name) and target.id in ("revision", "down_revision"):
                    values[target.id] = ast.literal_eval(node.value)
    if not isinstance(values.get("revision"), str):
        raise ValueError(f"{script}: no revision string")
    down = values.get("down_revision")
    if down is not None and not isinstance(down, str):
        raise ValueError(f"{script}: down_revision must be one revision (no merges)")
    return values["revision"], down


@cache
def head_revision() -> str:
    """The newest migration: the one revision no other script names as its down_revision."""
    pairs = [_script_revisions(p) for p in sorted((MIGRATIONS / "versions").glob("*.py"))
             if p.name != "__init__.py"]
    downs = {down for _, down in pairs}
    heads = [rev for rev, _ in pairs if rev not in downs]
    if len(heads) != 1:
        raise ValueError(f"db/migrations must have one head, found {heads}")
    return heads[0]


def current_revision(engine: Engine) -> str | None:
    """The store's revision, or None for a store that was never migrated."""
    with engine.connect() as connection:
        if not inspect(connection).has_table(VERSION_TABLE):
            return None
        rows = connection.execute(text(f"SELECT version_num FROM {VERSION_TABLE}")).scalars()
        revisions = list(rows)
    return revisions[0] if len(revisions) == 1 else None


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Brings the database to ``revision``; a no-op where it is there already."""
    if revision in ("head", head_revision()) and current_revision(engine) == head_revision():
        return
    from alembic import command

    config = alembic_config()
    with engine.connect().execution_options(**WRITE_OPTIONS) as connection:
        with connection.begin():
            config.attributes["connection"] = connection
            command.upgrade(config, revision)
