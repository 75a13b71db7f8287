import json

import pytest

from common.errors import TeelabError
from common.files import read_json, write_json_atomic
from model.data import dataset_folder as df


def test_default_split_is_stable_and_near_80_20():
    names = [f"img_{i:05d}.jpg" for i in range(2000)]
    splits = [df.default_split(n) for n in names]
    assert splits == [df.default_split(n) for n in names]
    share = splits.count("train") / len(splits)
    assert 0.76 < share < 0.84


def test_explicit_split_wins():
    assert df.image_split({"file_name": "a.jpg", "split": "test"}) == "test"


def test_labelled_flag_defaults_to_true():
    assert df.is_labelled({"file_name": "a.jpg"})
    assert not df.is_labelled({"file_name": "a.jpg", "labelled": False})


def test_check_dataset_folder_names_what_is_missing(tmp_path):
    with pytest.raises(TeelabError, match="no images/"):
        df.check_dataset_folder(tmp_path)
    (tmp_path / "images").mkdir()
    with pytest.raises(TeelabError, match="no task file"):
        df.check_dataset_folder(tmp_path)
    write_json_atomic(tmp_path / "state.json", df.coco_document([], [], ["flat"]))
    # export.json counts images and annotations; it is not a task file.
    (tmp_path / "export.json").write_text(json.dumps({"images": 3, "annotations": {"state": 2}}))
    assert df.check_dataset_folder(tmp_path) == ["state"]


def test_malformed_json_is_named(tmp_path):
    bad = tmp_path / "state.json"
    bad.write_text("{not json")
    with pytest.raises(TeelabError, match="state.json: malformed JSON"):
        read_json(bad)


@pytest.mark.parametrize("name", ["../x.jpg", "/etc/passwd", "a/../../b.png", ""])
def test_file_names_never_leave_the_folder(tmp_path, name):
    with pytest.raises(TeelabError, match="outside"):
        df.safe_image_path(tmp_path, name)


def test_categories_are_numbered_from_one():
    assert [c["id"] for c in df.categories(["a", "b", "c"])] == [1, 2, 3]
