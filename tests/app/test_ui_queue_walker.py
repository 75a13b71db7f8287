"""The UI's queue walker and action names: plain objects, tested without a browser."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from app.ui.actions import Action
from app.ui.hotkeys import HOTKEYS
from app.ui.queue_panel import QueueWalker
from common.errors import TeelabError
from labeller import edits
from labeller.importer import import_source
from labeller.locks import lock_image
from labeller.records import load_image
from labeller.workspace import Workspace
from tests.store_datasets import make_dataset

UI = Path(__file__).resolve().parents[2] / "app" / "ui"


@pytest.fixture
def store(tmp_path):
    ws = Workspace.create(tmp_path / "ws")
    report = import_source(ws, make_dataset(tmp_path / "src", n=3))
    yield ws, report.image_ids
    ws.close()


def test_the_walker_hands_out_held_images_and_remembers_them(store):
    ws, ids = store
    walker = QueueWalker(ws, "ann", mode="random")
    first = walker.first()
    assert first.image_id in ids and not first.notices
    second = walker.next(first.image_id)
    assert second.image_id not in (None, first.image_id)
    back = walker.previous()
    assert back.image_id == first.image_id
    assert walker.previous().notices[0].title == "At the start"
    # Another annotator cannot take an image this one holds.
    with pytest.raises(TeelabError):
        lock_image(ws, "bob", first.image_id)


def test_opening_a_held_image_gives_the_next_one_and_says_why(store):
    ws, ids = store
    lock_image(ws, "bob", ids[0])
    walker = QueueWalker(ws, "ann", mode="random")
    move = walker.open(f"#{ids[0]}", None)
    assert move.image_id not in (None, ids[0])
    assert move.notices[0].title == "Image held"
    with pytest.raises(TeelabError, match="image id"):
        walker.open("banana", None)


def test_an_empty_label_queue_falls_through_to_the_next_mode(store):
    ws, ids = store
    for image_id in ids:  # imported labels count as reviewed; make sure of it
        record = load_image(ws, image_id)
        if record.status != "reviewed":
            lock_image(ws, "ann", image_id)
            edits.mark_reviewed(ws, "ann", image_id, record.version)
    walker = QueueWalker(ws, "ann")
    move = walker.first()
    assert move.mode is not None and move.mode != "label" and walker.mode == move.mode
    assert move.notices[0].title == "Nothing in the label queue"
    nothing = QueueWalker(ws, "ann").next(move.image_id, mode="label", skip=[])
    assert nothing.image_id is None and not nothing.empty
    assert nothing.notices[0].title == "Queue empty"


def test_every_action_has_a_handler_and_every_hotkey_names_an_action():
    """The session's table names each Action once; nothing dispatches by string."""
    source = (UI / "session.py").read_text()
    tree = ast.parse(source)
    table = next(node for node in ast.walk(tree) if isinstance(node, ast.Dict)
                 and len(node.keys) > 20)
    named = [key.attr for key in table.keys if isinstance(key, ast.Attribute)]
    assert sorted(named) == sorted(a.name for a in Action)
    assert all(isinstance(h.action, Action) for h in HOTKEYS)
    for path in UI.glob("*.py"):
        assert "getattr(self" not in path.read_text(), path
