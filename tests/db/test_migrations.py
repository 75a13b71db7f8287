"""The store's schema comes from Alembic migrations, and an older store is upgraded on open."""

import sqlite3
from datetime import datetime

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import inspect, text

from db.engine import make_engine, sqlite_url
from db.migrate import alembic_config, current_revision, head_revision, upgrade
from db.models import Base
from labeller.opening import open_workspace
from labeller.summary import SUMMARY_VERSION
from labeller.workspace import CONFIG_FILE, DB_FILE, Workspace
from tests.store_support import db_url, new_database  # noqa: F401


def _url(tmp_path, db_url):  # noqa: F811
    return db_url or sqlite_url(tmp_path / "t.db")


def test_migrations_build_exactly_the_models(tmp_path, db_url):  # noqa: F811
    engine = make_engine(_url(tmp_path, db_url))
    upgrade(engine)
    assert current_revision(engine) == head_revision()
    with engine.connect() as connection:
        differences = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    assert differences == []
    names = {ix["name"] for ix in inspect(engine).get_indexes("images")}
    assert {"ix_images_label_queue", "ix_images_error_queue", "ix_images_occluded_queue",
            "ix_images_uncertain_queue", "ix_images_diverse_queue",
            "ix_images_mix_queue"} <= names
    assert "image_embeddings" in inspect(engine).get_table_names()
    engine.dispose()


def test_head_read_from_the_scripts_is_alembics_head(tmp_path):
    assert head_revision() == ScriptDirectory.from_config(alembic_config()).get_current_head()
    engine = make_engine(sqlite_url(tmp_path / "t.db"))
    assert current_revision(engine) is None  # never migrated: no version table
    upgrade(engine, "0001")
    assert current_revision(engine) == "0001"
    upgrade(engine)  # behind head: Alembic runs
    assert current_revision(engine) == head_revision()
    engine.dispose()


def test_the_learning_queue_migration_follows_the_pile_tools_one(tmp_path):
    script = ScriptDirectory.from_config(alembic_config())
    assert script.get_revision("0007").down_revision == "0006"
    assert head_revision() == "0007"
    engine = make_engine(sqlite_url(tmp_path / "t.db"))
    upgrade(engine, "0006")  # a store as issue 20's release left it
    now = datetime(2024, 1, 1)
    with engine.begin() as conn:
        conn.execute(text(
            "INSERT INTO images (sha256, file_name, media_name, width, height, size_bytes, "
            "status, version, created_at) VALUES ('abc', 'a.png', 'abc.png', 100, 80, 10, "
            "'unreviewed', 0, :now)"), {"now": now})
    upgrade(engine)
    with engine.connect() as conn:
        row = conn.execute(text("SELECT doubt, diverse_rank, mix_rank FROM images")).one()
    assert tuple(row) == (0.0, 2**31 - 1, 2**31 - 1)  # unranked until pre-annotated
    engine.dispose()


def test_an_older_workspace_is_upgraded_when_opened(tmp_path, db_url):  # noqa: F811
    path = tmp_path / "old"
    path.mkdir()
    url = _url(tmp_path, db_url) if db_url else sqlite_url(path / DB_FILE)
    (path / CONFIG_FILE).write_text("{}" if not db_url else f'{{"db": "{url}"}}')
    engine = make_engine(url)
    upgrade(engine, "0001")  # the store as the first release of teelab left it
    now = datetime(2024, 1, 1)
    with engine.begin() as conn:
        def insert(sql: str, **values) -> int:
            return conn.execute(text(sql + " RETURNING id"), {"now": now, **values}).scalar()
        task = insert("INSERT INTO tasks (name, type, shapes, excludes, position) "
                      "VALUES ('state', 'segment', 'own', '[]', 0)")
        flat = insert("INSERT INTO classes (task_id, \"index\", name) VALUES (:t, 0, 'flat')",
                      t=task)
        image = insert(
            "INSERT INTO images (sha256, file_name, media_name, width, height, size_bytes, "
            "status, version, created_at) VALUES ('abc', 'a.png', 'abc.png', 100, 80, 10, "
            "'unreviewed', 0, :now)")
        shape = insert(
            "INSERT INTO shapes (image_id, task_id, polygon, bbox_x, bbox_y, bbox_w, bbox_h, "
            "area, source, status, created_at, updated_at) VALUES (:i, :t, "
            "'[[10, 10, 50, 10, 50, 50]]', 10, 10, 40, 40, 800, 'model', 'proposed', :now, :now)",
            i=image, t=task)
        insert("INSERT INTO labels (shape_id, task_id, class_id, source, status, score, "
               "updated_at, extra) VALUES (:s, :t, :c, 'model', 'proposed', 0.3, :now, '{}')",
               s=shape, t=task, c=flat)
    engine.dispose()

    def stored(ws):
        with ws.engine.connect() as conn:
            row = conn.execute(text("SELECT n_shapes, n_proposed, uncertainty, summary_version "
                                    "FROM images WHERE id = :i"), {"i": image}).one()
            return tuple(row), conn.execute(text("SELECT count(*) FROM classes")).scalar()

    # Opening only connects and migrates: the rows stay as the old release left them.
    with Workspace.open(path) as ws:
        assert current_revision(ws.engine) == head_revision()
        assert stored(ws) == ((0, 0, 0.0, 0), 1)
    # The commands' open does the upkeep.
    with open_workspace(path) as ws:
        # The schema's other classes and tasks were added, and the grasp profile's 3 actions.
        assert stored(ws) == ((1, 1, 0.7, SUMMARY_VERSION), 7 + 2 + 4 + 3)
        assert ws.catalog.class_id("parts", "sleeve")


def test_sqlite_store_runs_in_wal_mode_with_foreign_keys(tmp_path):
    with Workspace.create(tmp_path / "ws") as ws:
        with ws.engine.connect() as conn:
            assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
            assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
    raw = sqlite3.connect(tmp_path / "ws" / DB_FILE)
    assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"  # persistent
    raw.close()


def test_a_workspace_remembers_its_database_url(tmp_path, monkeypatch):
    monkeypatch.delenv("TEELAB_DB", raising=False)
    url = new_database()
    Workspace.create(tmp_path / "ws", url).close()
    assert not (tmp_path / "ws" / DB_FILE).exists()
    with Workspace.open(tmp_path / "ws") as ws:
        assert ws.engine.dialect.name == "postgresql"
