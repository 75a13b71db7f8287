"""Edits: one transaction and one audit row each, undo and redo, stale edits refused."""

import threading
from datetime import timedelta

import pytest
from sqlalchemy import select, update

from common.clock import utcnow
from common.errors import TeelabError
from db.models import AuditEntry, Image
from labeller import edits
from labeller.importer import import_source
from labeller.locks import ImageHeldError, StaleEditError, lock_image, release_image
from labeller.records import load_image
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401

BOX = [[40, 40, 80, 40, 80, 80, 40, 80]]


@pytest.fixture
def filled(workspace, tmp_path):  # noqa: F811
    report = import_source(workspace, make_dataset(tmp_path / "src", n=3))
    return workspace, report.image_ids[0]


def _garments(record):
    return [s for s in record.shapes if s.task == "state"]


def _audit(ws):
    with ws.session() as session:
        return session.scalars(select(AuditEntry).order_by(AuditEntry.id)).all()


def test_relabel_writes_one_audit_row_with_before_and_after(filled):
    ws, image_id = filled
    record = load_image(ws, image_id)
    garment = _garments(record)[0]
    result = edits.relabel(ws, "ann", image_id, record.version, garment.id, "state", "fold-4")
    assert result.version == record.version + 1
    after = load_image(ws, image_id).shape(garment.id)
    assert after.labels["state"].class_name == "fold-4"
    assert after.labels["state"].status == "accepted"  # imported, so no model class to keep
    (row,) = _audit(ws)
    assert (row.user, row.action, row.image_id) == ("ann", "relabel", image_id)
    assert list(row.before["shapes"]) == [str(garment.id)]
    old = row.before["shapes"][str(garment.id)]["labels"]
    new = row.after["shapes"][str(garment.id)]["labels"]
    assert [lb["class_id"] for lb in old] != [lb["class_id"] for lb in new]


def test_each_edit_does_what_it_says(filled):
    ws, image_id = filled
    rec = load_image(ws, image_id)
    garment = _garments(rec)[1]
    v = edits.add_shape(ws, "ann", image_id, rec.version, "state", BOX,
                        {"state": "stack", "layer": "top"})
    new_id = v.shape_ids[0]
    v = edits.add_part(ws, "ann", image_id, v.version, new_id, [[45, 45, 60, 45, 60, 60]],
                       "collar")
    part_id = v.shape_ids[0]
    v = edits.replace_polygon(ws, "ann", image_id, v.version, new_id,
                              [[30, 30, 90, 30, 90, 90, 30, 90]])
    v = edits.reject(ws, "ann", image_id, v.version, garment.id, task="layer")
    rec = load_image(ws, image_id)
    assert rec.shape(new_id).polygon == [[30, 30, 90, 30, 90, 90, 30, 90]]
    assert rec.shape(new_id).status == "edited" and rec.shape(part_id).parent_id == new_id
    assert rec.shape(garment.id).labels["layer"].status == "rejected"
    assert rec.shape(garment.id).labels["state"].status == "accepted"
    v = edits.delete_shape(ws, "ann", image_id, v.version, new_id)
    rec = load_image(ws, image_id)
    assert new_id not in {s.id for s in rec.shapes} and part_id not in {s.id for s in rec.shapes}
    assert [r.action for r in _audit(ws)] == ["add_shape", "add_part", "replace_polygon",
                                             "reject", "delete_shape"]
    with pytest.raises(TeelabError, match="does not label"):
        edits.relabel(ws, "ann", image_id, v.version, garment.id, "parts", "collar")
    with pytest.raises(TeelabError, match="unknown class"):
        edits.relabel(ws, "ann", image_id, v.version, garment.id, "state", "folded")
    with pytest.raises(TeelabError, match="at least 3"):
        edits.replace_polygon(ws, "ann", image_id, v.version, garment.id, [[1, 1, 5, 5]])
    assert load_image(ws, image_id).version == v.version  # refused edits change nothing


def test_set_layer_order_derives_top_and_occluded(filled):
    ws, _ = filled
    rec = load_image(ws, 2)  # scene 1 is a pile: its first garment lies under the second
    a, b = _garments(rec)
    result = edits.set_layer_order(ws, "ann", rec.id, rec.version, [a.id, b.id])
    rec = load_image(ws, rec.id)
    assert (rec.shape(a.id).layer_order, rec.shape(b.id).layer_order) == (0, 1)
    assert rec.shape(a.id).labels["layer"].class_name == "top"
    assert rec.shape(b.id).labels["layer"].class_name == "occluded"
    edits.set_layer_order(ws, "ann", rec.id, result.version, [b.id, a.id])
    rec = load_image(ws, rec.id)
    assert rec.shape(b.id).labels["layer"].class_name == "top"
    assert rec.shape(a.id).labels["layer"].class_name == "occluded"


def test_stale_edits_are_refused(filled):
    ws, image_id = filled
    rec = load_image(ws, image_id)
    garment = _garments(rec)[0]
    edits.relabel(ws, "ann", image_id, rec.version, garment.id, "state", "strip")
    with pytest.raises(StaleEditError, match=f"changed since version {rec.version}"):
        edits.relabel(ws, "bob", image_id, rec.version, garment.id, "state", "stack")
    assert load_image(ws, image_id).shape(garment.id).labels["state"].class_name == "strip"


def test_undo_and_redo_walk_one_users_history(filled):
    ws, image_id = filled
    rec = load_image(ws, image_id)
    garment = _garments(rec)[0]
    original = rec.shape(garment.id)
    v1 = edits.relabel(ws, "ann", image_id, rec.version, garment.id, "state", "strip")
    v2 = edits.replace_polygon(ws, "ann", image_id, v1.version, garment.id, BOX)
    added = edits.add_shape(ws, "ann", image_id, v2.version, "state", BOX, {"state": "stack"})
    edits.undo(ws, "ann")
    assert added.shape_ids[0] not in {s.id for s in load_image(ws, image_id).shapes}
    edits.undo(ws, "ann")
    edits.undo(ws, "ann")
    restored = load_image(ws, image_id).shape(garment.id)
    assert restored.polygon == original.polygon and restored.labels == original.labels
    assert edits.undo(ws, "ann") is None
    edits.redo(ws, "ann")
    edits.redo(ws, "ann")
    rec = load_image(ws, image_id)
    assert rec.shape(garment.id).polygon == BOX
    assert rec.shape(garment.id).labels["state"].class_name == "strip"
    edits.redo(ws, "ann")
    assert added.shape_ids[0] in {s.id for s in load_image(ws, image_id).shapes}
    assert edits.redo(ws, "ann") is None
    # A new edit clears what could be redone.
    edits.undo(ws, "ann")
    rec = load_image(ws, image_id)
    edits.relabel(ws, "ann", image_id, rec.version, garment.id, "state", "fold-2")
    assert edits.redo(ws, "ann") is None
    assert [r.action for r in _audit(ws)][-3:] == ["redo", "undo", "relabel"]


def test_undo_refuses_to_overwrite_someone_elses_later_edit(filled):
    ws, image_id = filled
    rec = load_image(ws, image_id)
    a, b = _garments(rec)
    mine = edits.relabel(ws, "ann", image_id, rec.version, a.id, "state", "strip")
    edits.relabel(ws, "bob", image_id, mine.version, b.id, "state", "stack")
    with pytest.raises(StaleEditError, match="cannot undo: .* changed by someone else"):
        edits.undo(ws, "ann")
    assert load_image(ws, image_id).shape(a.id).labels["state"].class_name == "strip"


def test_image_locks_keep_others_off_until_they_expire(filled):
    ws, image_id = filled
    lock_image(ws, "ann", image_id)
    rec = load_image(ws, image_id)
    garment = _garments(rec)[0]
    with pytest.raises(ImageHeldError, match="held by ann"):
        lock_image(ws, "bob", image_id)
    with pytest.raises(ImageHeldError):
        edits.relabel(ws, "bob", image_id, rec.version, garment.id, "state", "strip")
    edits.relabel(ws, "ann", image_id, rec.version, garment.id, "state", "strip")
    with ws.write() as session:  # let the lock run out
        session.execute(update(Image).where(Image.id == image_id)
                        .values(locked_until=utcnow() - timedelta(seconds=1)))
    assert lock_image(ws, "bob", image_id).user == "bob"
    release_image(ws, "bob")
    assert load_image(ws, image_id).locked_by is None


def test_mark_reviewed_marks_every_task_labelled_and_undo_takes_it_back(workspace, tmp_path):  # noqa: F811
    folder = tmp_path / "imgs"
    make_dataset(tmp_path / "src", n=1)
    folder.mkdir()
    (folder / "a.jpg").write_bytes((tmp_path / "src" / "images" / "scene_000.jpg").read_bytes())
    (image_id,) = import_source(workspace, folder).image_ids
    rec = load_image(workspace, image_id)
    assert rec.status == "unreviewed" and rec.labelled == {}
    added = edits.add_shape(workspace, "ann", image_id, rec.version, "state", BOX,
                            {"state": "flat", "layer": "top"})
    edits.mark_reviewed(workspace, "ann", image_id, added.version)
    rec = load_image(workspace, image_id)
    assert rec.status == "reviewed"
    assert rec.labelled == {"state": True, "layer": True, "parts": True, "grasp": True}
    edits.undo(workspace, "ann")
    rec = load_image(workspace, image_id)
    assert rec.status == "unreviewed" and rec.labelled == {}
    assert len(rec.shapes) == 1


def test_two_threads_editing_one_version_one_wins_one_is_told(filled):
    ws, image_id = filled
    rec = load_image(ws, image_id)
    garment = _garments(rec)[0]
    barrier = threading.Barrier(2)
    outcomes = {}

    def edit(user: str, class_name: str) -> None:
        barrier.wait()
        try:
            edits.relabel(ws, user, image_id, rec.version, garment.id, "state", class_name)
            outcomes[user] = "won"
        except StaleEditError as exc:
            outcomes[user] = exc

    threads = [threading.Thread(target=edit, args=a) for a in (("ann", "strip"), ("bob", "stack"))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    winners = [u for u, o in outcomes.items() if o == "won"]
    losers = [u for u, o in outcomes.items() if isinstance(o, StaleEditError)]
    assert len(winners) == 1 and len(losers) == 1, outcomes
    final = load_image(ws, image_id)
    assert final.version == rec.version + 1
    expected = {"ann": "strip", "bob": "stack"}[winners[0]]
    assert final.shape(garment.id).labels["state"].class_name == expected
    assert [r.user for r in _audit(ws)] == winners
