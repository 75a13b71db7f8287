"""The one atomic write: a reader sees the old file or the whole new one, never a part."""

import json
import os

import pytest

from common.errors import TeelabError
from common.files import atomic_path, copy_atomic, read_json, write_json_atomic, write_text_atomic


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "state.json"
    write_json_atomic(target, {"v": 1})
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text('{"v": 2, "half', encoding="utf-8")
        raise RuntimeError("killed mid-write")
    assert read_json(target) == {"v": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]


def test_the_temporary_is_a_dot_name_beside_the_target_until_the_rename(tmp_path):
    target = tmp_path / "out.txt"
    with atomic_path(target) as tmp:
        tmp.write_text("all of it", encoding="utf-8")
        assert tmp.parent == tmp_path and tmp.name.startswith(".out.txt.")
        assert str(os.getpid()) in tmp.name
        assert not target.exists()  # nothing at the target before the block ends
    assert target.read_text(encoding="utf-8") == "all of it"
    assert not tmp.exists()


def test_text_copy_and_json_round_trip(tmp_path):
    write_text_atomic(tmp_path / "a.txt", "héllo\n")
    copy_atomic(tmp_path / "a.txt", tmp_path / "b.txt")
    assert (tmp_path / "b.txt").read_bytes() == "héllo\n".encode()
    write_json_atomic(tmp_path / "doc.json", {"images": [1, 2], "name": "ü"})
    assert json.loads((tmp_path / "doc.json").read_text(encoding="utf-8")) == {"images": [1, 2], "name": "ü"}


def test_a_malformed_or_missing_json_file_is_one_clear_error(tmp_path):
    (tmp_path / "bad.json").write_text('{"images": [', encoding="utf-8")
    with pytest.raises(TeelabError, match=r"bad\.json: malformed JSON .* line 1"):
        read_json(tmp_path / "bad.json")
    with pytest.raises(TeelabError, match=r"gone\.json: cannot read"):
        read_json(tmp_path / "gone.json")
