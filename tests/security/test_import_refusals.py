"""Classes 3 and 4 of issue 14: one bad annotation refuses that annotation or its image by
name, never the rest of the import; and nothing is imported silently wrong."""

import json

import cv2
import numpy as np

from tests.conftest import run_teelab
from tests.security.hostile import (
    annotation,
    assert_one_line_error,
    entry,
    good_images,
    imported,
    refused_reasons,
    state_file,
    write_image,
)


def _import(tmp_path):
    result = run_teelab("import", "data", "--workspace", "ws", "--json", cwd=tmp_path)
    return result, imported(result) if result.stdout.startswith("{") else None


def test_one_bad_annotation_refuses_only_its_image(tmp_path):
    data = tmp_path / "data"
    images = good_images(data, ["a-good.png", "b-nosize.png", "c-nullbox.png", "d-good.png"])
    state_file(data, images, [
        annotation(1, 1),
        annotation(2, 2, {"counts": "PPYo1"}),                   # RLE without size
        annotation(3, 3, [], bbox=[None, 5, 10, 10]),             # bbox holding null
        annotation(4, [4], None),                                 # image_id a list
        annotation(5, 4),
    ])
    result, report = _import(tmp_path)
    assert_one_line_error(result, "b-nosize.png", "c-nullbox.png")
    reasons = refused_reasons(report)
    assert "annotation 2: an RLE mask has no [height, width] size" in reasons["b-nosize.png"]
    assert "annotation 3: bbox [None, 5, 10, 10] is not four numbers" in reasons["c-nullbox.png"]
    assert "annotation 4: image_id [4] is not an integer" in reasons["state.json"]
    assert report["added"] == 2 and report["annotations"] == {"state": 2}


def _truncated_jpeg(path) -> None:
    """A JPEG cut in the middle of its image data, with the end marker put back."""
    write_image(path.with_suffix(".png"), 7)
    pixels = cv2.imread(str(path.with_suffix(".png")))
    path.with_suffix(".png").unlink()
    ok, encoded = cv2.imencode(".jpg", cv2.resize(pixels, None, fx=1, fy=1), [
        cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    data = encoded.tobytes()
    path.write_bytes(data[:len(data) * 2 // 3] + b"\xff\xd9")


def test_nothing_imported_silently_wrong(tmp_path):
    data = tmp_path / "data"
    images = good_images(data, ["a-good.png", "b-twin.png", "c-twin.png", "d-infinite.png"])
    images[2]["id"] = images[1]["id"]                 # two images with the same id
    _truncated_jpeg(data / "images" / "e-cut.jpg")
    images.append(entry(5, "e-cut.jpg"))
    anns = [annotation(1, 1), annotation(2, 2), annotation(3, 2, category_id=2),
            annotation(4, 4), annotation(6, 99), annotation(7, 5)]
    state_file(data, images, anns)
    text = (data / "state.json").read_text().replace('"area": 625, "iscrowd": 0}, '
                                                    '{"id": 6', '"area": 625, "iscrowd": 0}, '
                                                    '{"id": 6', 1)
    text = text.replace('{"id": 4, "image_id": 4, "category_id": 1, "segmentation": '
                        '[[5, 5, 30, 5, 30, 30, 5, 30]], "bbox": [5, 5, 25, 25], "area": 625',
                        '{"id": 4, "image_id": 4, "category_id": 1, "segmentation": '
                        '[[5, 5, 30, 5, 30, 30, 5, 30]], "bbox": [5, 5, 25, 25], '
                        '"area": Infinity')
    assert "Infinity" in text
    (data / "state.json").write_text(text)

    result, report = _import(tmp_path)
    assert_one_line_error(result, "b-twin.png", "c-twin.png", "d-infinite.png", "e-cut.jpg")
    reasons = refused_reasons(report)
    assert "image id 2 is also the id of c-twin.png" in reasons["b-twin.png"]
    assert "image id 2 is also the id of b-twin.png" in reasons["c-twin.png"]
    assert "not finite" in reasons["d-infinite.png"]
    assert "truncated JPEG" in reasons["e-cut.jpg"]
    assert "annotation 6: image_id 99 names no image" in reasons["state.json"]
    assert report["added"] == 1 and report["annotations"] == {"state": 1}

    exported = run_teelab("export", "out", "--workspace", "ws", cwd=tmp_path)
    assert exported.returncode == 0, exported.stderr

    def refuse(constant):
        raise AssertionError(f"{constant} in an exported file")

    for task_file in (tmp_path / "out").glob("*.json"):
        json.loads(task_file.read_text(), parse_constant=refuse)
    state = json.loads((tmp_path / "out" / "state.json").read_text())
    assert [i["file_name"] for i in state["images"]] == ["a-good.png"]
    assert np.isfinite([a["area"] for a in state["annotations"]]).all()
