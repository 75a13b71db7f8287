"""Bad input is reported by file and reason, the rest lands, and nothing stored changes."""

import json
import struct
import zlib

import cv2
import numpy as np
import pytest
from sqlalchemy import inspect, select

from common.files import write_json_atomic
from labeller import media
from labeller.importer import import_source
from labeller.workspace import Workspace
from model.data import dataset_folder as dsf
from tests.conftest import run_teelab
from tests.store_datasets import make_dataset
from tests.store_support import db_url  # noqa: F401

W, H = 64, 48


def _png_chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def huge_png(path, width=20000, height=20000) -> None:
    """A valid 1-bit PNG of ``width`` x ``height``, written without ever holding it in memory."""
    compressor = zlib.compressobj(9)
    row = b"\x00" * (1 + (width + 7) // 8)
    data = b"".join(compressor.compress(row) for _ in range(height)) + compressor.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    path.write_bytes(media.PNG_SIGNATURE + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", data)
                     + _png_chunk(b"IEND", b""))


def _image(path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    cv2.imwrite(str(path), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))


def _entry(image_id, name):
    return {"id": image_id, "file_name": name, "width": W, "height": H}


def _ann(ann_id, image_id, category, seg):
    return {"id": ann_id, "image_id": image_id, "category_id": category, "segmentation": seg,
            "bbox": [0, 0, 1, 1], "area": 1, "iscrowd": 0}


SQUARE = [[5, 5, 30, 5, 30, 30, 5, 30]]


def bad_dataset(folder):
    images = folder / "images"
    images.mkdir(parents=True)
    for i, name in enumerate(("good1.jpg", "good2.png", "good3.png", "poly2.png", "badcat.png")):
        _image(images / name, i)
    (images / "zero.jpg").write_bytes(b"")
    good = (images / "good1.jpg").read_bytes()
    (images / "truncated.jpg").write_bytes(good[: len(good) * 2 // 3])
    (images / "text.png").write_text("this is not a picture\n")
    huge_png(images / "huge.png")
    names = ["good1.jpg", "good2.png", "good3.png", "poly2.png", "badcat.png", "zero.jpg",
             "truncated.jpg", "text.png", "huge.png"]
    state = dsf.coco_document([_entry(i + 1, n) for i, n in enumerate(names)], [
        _ann(1, 1, 1, SQUARE), _ann(2, 2, 2, SQUARE),
        _ann(3, 4, 1, [[5, 5, 30, 5]]),     # a polygon of 2 points
        _ann(4, 5, 42, SQUARE),             # an unknown category_id
    ], ["flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table"])
    write_json_atomic(folder / "state.json", state)
    (folder / "layer.json").write_text('{"images": [ {"id": 1,, ]')  # malformed JSON
    return folder


EXPECTED_REFUSED = {
    "zero.jpg": "empty file", "truncated.jpg": "truncated JPEG", "text.png": "not a PNG",
    "huge.png": "20000x20000 is 400 MP, over the 100 MP limit", "poly2.png": "2 points",
    "badcat.png": "unknown category_id 42", "layer.json": "malformed JSON",
}


def _store_rows(ws: Workspace) -> dict:
    """Every row of every table, as plain tuples."""
    tables = {}
    with ws.engine.connect() as conn:
        for table in inspect(ws.engine).get_table_names():
            rows = conn.exec_driver_sql(f'SELECT * FROM "{table}"').all()
            tables[table] = sorted(tuple(map(str, r)) for r in rows)
    return tables


def test_bad_items_are_named_the_rest_lands_and_the_store_keeps_its_rows(tmp_path, db_url):  # noqa: F811
    ws_path = tmp_path / "ws"
    db = ["--db", db_url] if db_url else []
    first = make_dataset(tmp_path / "first", n=3)
    assert run_teelab("import", first, "--workspace", ws_path, *db).returncode == 0
    with Workspace.open(ws_path, db_url) as ws:
        before = _store_rows(ws)
        media_before = set((ws_path / "media").iterdir())

    result = run_teelab("import", bad_dataset(tmp_path / "bad"), "--workspace", ws_path, *db,
                        "--json")
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("teelab: error: refused")
    report = json.loads(result.stdout)
    refused = {item["file"]: item["reason"] for item in report["refused_items"]}
    assert refused.keys() == EXPECTED_REFUSED.keys()
    for name, fragment in EXPECTED_REFUSED.items():
        assert fragment in refused[name], (name, refused[name])
    assert report["added"] == 3

    with Workspace.open(ws_path, db_url) as ws:
        after = _store_rows(ws)
        media_after = set((ws_path / "media").iterdir())
        from db.models import Image
        with ws.session() as session:
            landed = set(session.scalars(select(Image.file_name)))
    assert {"good1.jpg", "good2.png", "good3.png"} <= landed
    assert not landed & {"zero.jpg", "truncated.jpg", "text.png", "huge.png", "poly2.png",
                         "badcat.png"}
    for table, rows in before.items():
        if table == "alembic_version":
            continue
        # The old rows are all still there, unchanged; new rows only belong to the new images.
        assert set(rows) <= set(after[table]), table
    assert len(after["images"]) == len(before["images"]) + 3
    assert len(after["shapes"]) == len(before["shapes"]) + 2
    assert media_before <= media_after and len(media_after - media_before) == 3


def test_a_huge_png_is_refused_from_its_header_without_decoding(tmp_path, monkeypatch, db_url):  # noqa: F811
    folder = tmp_path / "imgs"
    folder.mkdir()
    huge_png(folder / "huge.png")
    _image(folder / "small.png", 1)
    decoded = []
    real = media.check_decodes
    monkeypatch.setattr(media, "check_decodes",
                        lambda data, w, h: decoded.append((w, h)) or real(data, w, h))
    with Workspace.create(tmp_path / "ws", db_url) as ws:
        report = import_source(ws, folder)
    assert [name for name, _ in report.refused] == ["huge.png"]
    assert decoded == [(W, H)]


def test_duplicates_by_content_are_skipped_and_reported(tmp_path, db_url):  # noqa: F811
    folder = tmp_path / "imgs"
    folder.mkdir()
    _image(folder / "a.png", 1)
    (folder / "copy-of-a.png").write_bytes((folder / "a.png").read_bytes())
    with Workspace.create(tmp_path / "ws", db_url) as ws:
        first = import_source(ws, folder)
        again = import_source(ws, folder)
    assert first.added == ["a.png"]
    assert first.skipped == [("copy-of-a.png", "duplicate of a.png in this import")]
    assert again.added == [] and len(again.skipped) == 2
    assert all("duplicate of stored image a.png" == reason for _, reason in again.skipped)


@pytest.mark.parametrize("name", ["../outside.png", "/etc/passwd"])
def test_file_names_that_reach_outside_the_dataset_are_refused(tmp_path, name, db_url):  # noqa: F811
    folder = tmp_path / "ds"
    (folder / "images").mkdir(parents=True)
    _image(tmp_path / "outside.png", 2)
    write_json_atomic(folder / "state.json", dsf.coco_document(
        [{"id": 1, "file_name": name, "width": W, "height": H}], [], ["flat"]))
    with Workspace.create(tmp_path / "ws", db_url) as ws:
        report = import_source(ws, folder)
    assert report.added == []
    assert report.refused == [(name, f"file name {name!r} reaches outside the dataset folder")]


def test_polygons_outside_the_image_and_layer_without_garment_refuse_the_image(tmp_path, db_url):  # noqa: F811
    folder = tmp_path / "ds"
    (folder / "images").mkdir(parents=True)
    for name in ("out.png", "orphan.png", "ok.png"):
        _image(folder / "images" / name, hash(name) % 100)
    images = [_entry(1, "out.png"), _entry(2, "orphan.png"), _entry(3, "ok.png")]
    classes = ["flat", "strip", "fold-2", "fold-4", "fold-s", "stack", "table"]
    write_json_atomic(folder / "state.json", dsf.coco_document(images, [
        _ann(1, 1, 1, [[5, 5, 300, 5, 300, 30]]), _ann(2, 2, 1, SQUARE), _ann(3, 3, 1, SQUARE)],
        classes))
    write_json_atomic(folder / "layer.json", dsf.coco_document(images, [
        _ann(9, 2, 1, SQUARE), _ann(3, 3, 1, SQUARE)], ["top", "occluded"]))
    with Workspace.create(tmp_path / "ws", db_url) as ws:
        report = import_source(ws, folder)
    reasons = dict(report.refused)
    assert report.added == ["ok.png"]
    assert "outside the 64x48 image" in reasons["out.png"]
    assert "layer.json annotation 9: no state annotation has the same id" in reasons["orphan.png"]
