"""The consistency checks find every planted error and nothing on a clean store."""

import json

from sqlalchemy import select

from common.files import write_json_atomic
from db.models import Image
from labeller import edits
from labeller.consistency import find_issues
from labeller.importer import import_source
from labeller.records import load_image
from model.data import dataset_folder as dsf
from tests.store_datasets import make_dataset
from tests.store_support import db_url, workspace  # noqa: F401

# make_dataset's scenes cycle: image 1 gaps, 2 pile, 3 table, 4 gaps, 5 pile, ...
GAPS, PILE, TABLE = (1, 4, 7, 10), (2, 5, 8, 11), (3, 6, 9, 12)


def _shapes(ws, image_id, task):
    return [s for s in load_image(ws, image_id).shapes if s.task == task]


def _stored_findings(ws) -> dict[int, set]:
    """Per image with any: the findings its last write stored, checked against computing
    them again from its shapes now."""
    found = {}
    with ws.session() as session:
        image_ids = list(session.scalars(select(Image.id)))
    for image_id in image_ids:
        record = load_image(ws, image_id)
        stored = {(f.kind, f.shape_ids) for f in record.findings}
        fresh = find_issues(record.shapes, ws.schema, record.labelled.get("parts", False))
        assert stored == {(f.kind, f.shape_ids) for f in fresh}
        if stored:
            found[image_id] = stored
    return found


def _error_counts(ws):
    with ws.session() as session:
        return dict(session.execute(select(Image.id, Image.n_findings)).all())


def _layer_shifted(src, image_id: int, dx: float) -> None:
    """Moves the layer head's mask of one garment away from its state mask."""
    doc = json.loads(dsf.task_file(src, "layer").read_text())
    ann = next(a for a in doc["annotations"] if a["image_id"] == image_id
               and a["category_id"] == 1)
    ann["segmentation"] = [[v + dx if i % 2 == 0 else v for i, v in enumerate(r)]
                           for r in ann["segmentation"]]
    write_json_atomic(dsf.task_file(src, "layer"), doc)
    return ann["id"]


def test_a_clean_store_has_no_findings(workspace, tmp_path):  # noqa: F811
    import_source(workspace, make_dataset(tmp_path / "src", n=12))
    assert _stored_findings(workspace) == {}
    assert set(_error_counts(workspace).values()) == {0}


def test_every_planted_error_is_found_and_nothing_else(workspace, tmp_path):  # noqa: F811
    ws = workspace
    src = make_dataset(tmp_path / "src", n=12)
    _layer_shifted(src, PILE[1], dx=-70)
    ids = import_source(ws, src).image_ids
    assert ids == list(range(ids[0], ids[0] + 12))
    first = ids[0] - 1  # ids start at 1 on a fresh store; keep the arithmetic honest anyway
    image = {n: first + n for n in range(1, 13)}
    planted = {}

    # 1. a part moved out of its garment
    part = _shapes(ws, image[GAPS[0]], "parts")[0]
    rec = load_image(ws, image[GAPS[0]])
    edits.replace_polygon(ws, "ann", rec.id, rec.version, part.id, [[1, 1, 12, 1, 12, 12, 1, 12]])
    planted[rec.id] = {("part_outside_garment", (part.id, part.parent_id))}

    # 2. a garment with space around it marked occluded
    rec = load_image(ws, image[GAPS[1]])
    lone = _shapes(ws, rec.id, "state")[0]
    edits.relabel(ws, "ann", rec.id, rec.version, lone.id, "layer", "occluded")
    planted[rec.id] = {("occluded_not_covered", (lone.id,))}

    # 3a. in an ordered pile, the lower garment marked top
    rec = load_image(ws, image[PILE[0]])
    lower, upper = _shapes(ws, rec.id, "state")
    v = edits.set_layer_order(ws, "ann", rec.id, rec.version, [upper.id, lower.id])
    # (a stack: a flat one on top would also lack its sleeves, which lie under the other)
    v = edits.relabel(ws, "ann", rec.id, v.version, lower.id, "state", "stack")
    edits.relabel(ws, "ann", rec.id, v.version, lower.id, "layer", "top")
    planted[rec.id] = {("top_covered", (lower.id, upper.id))}

    # 3b. a new garment laid over another, both marked top
    rec = load_image(ws, image[GAPS[2]])
    under = _shapes(ws, rec.id, "state")[0]
    x, y, w, h = under.bbox
    box = [[x + w * 0.3, y + h * 0.3, x + w * 0.9, y + h * 0.3, x + w * 0.9, y + h * 0.9,
            x + w * 0.3, y + h * 0.9]]
    added = edits.add_shape(ws, "ann", rec.id, rec.version, "state", box,
                            {"state": "stack", "layer": "top"})
    planted[rec.id] = {("top_covered", (under.id, added.shape_ids[0]))}

    # 4. the layer head's mask far from the state mask (planted in the imported file)
    shifted = next(s for s in _shapes(ws, image[PILE[1]], "state")
                   if s.labels["layer"].polygon is not None)
    planted[image[PILE[1]]] = {("state_layer_mismatch", (shifted.id,))}

    # 5. a flat shirt whose sleeves were deleted
    rec = load_image(ws, image[GAPS[3]])
    shirt = _shapes(ws, rec.id, "state")[0]
    version = rec.version
    for sleeve in [p for p in _shapes(ws, rec.id, "parts")
                   if p.parent_id == shirt.id and p.labels["parts"].class_name == "sleeve"]:
        version = edits.delete_shape(ws, "ann", rec.id, version, sleeve.id).version
    planted[rec.id] = {("flat_without_sleeve", (shirt.id,))}

    # 6. a part added to the table
    rec = load_image(ws, image[TABLE[0]])
    table = next(s for s in _shapes(ws, rec.id, "state")
                 if s.labels["state"].class_name == "table")
    added = edits.add_part(ws, "ann", rec.id, rec.version, table.id,
                           [[15, 25, 30, 25, 30, 40, 15, 40]], "sleeve")
    planted[rec.id] = {("part_on_table", (added.shape_ids[0], table.id))}

    assert _stored_findings(ws) == planted
    counts = _error_counts(ws)
    assert {i for i, n in counts.items() if n} == set(planted)
    assert all(counts[i] == len(kinds) for i, kinds in planted.items())
