"""Class 5 of issue 14: export writes only under OUT, never through a link planted there,
and ``--force`` leaves exactly the new export."""

import os

from sqlalchemy import select, update

from db.models import Image
from labeller.workspace import Workspace
from tests.conftest import run_teelab
from tests.security.hostile import annotation, good_images, state_file


def _workspace(tmp_path, names):
    data = tmp_path / "data"
    images = good_images(data, names)
    state_file(data, images, [annotation(i + 1, i + 1) for i in range(len(names))])
    result = run_teelab("import", "data", "--workspace", "ws", cwd=tmp_path)
    assert result.returncode == 0, result.stderr


def _files(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if not p.is_dir())


def test_store_file_names_stay_under_out(tmp_path):
    _workspace(tmp_path, ["a.png", "b.png", "c.png"])
    outside = tmp_path / "outside"
    with Workspace.open(tmp_path / "ws") as ws, ws.write() as session:
        # What anyone with write access to a shared store could put there.
        ids = session.scalars(select(Image.id).order_by(Image.id)).all()
        session.execute(update(Image).where(Image.id == ids[0])
                        .values(file_name="../../../outside/x.png"))
        session.execute(update(Image).where(Image.id == ids[1])
                        .values(file_name=str(outside / "abs.png")))
        session.execute(update(Image).where(Image.id == ids[2]).values(split="../../up"))
    (tmp_path / "deep" / "er").mkdir(parents=True)
    for fmt in ("coco", "yolo"):
        out = tmp_path / "deep" / "er" / fmt
        result = run_teelab("export", f"deep/er/{fmt}", "--workspace", "ws", "--format", fmt,
                            cwd=tmp_path)
        assert result.returncode == 0, result.stderr
        assert not outside.exists()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "deep", "ws"]
        assert sorted(p.name for p in (tmp_path / "deep").iterdir()) == ["er"]
        assert sorted(p.name for p in (tmp_path / "deep" / "er").iterdir())[-1] == fmt
        assert "renamed  ../../../outside/x.png -> outside/x.png" in result.stdout
        written = _files(out)
        assert any(name.endswith("outside/abs.png") for name in written), written


def test_force_never_follows_links_and_leaves_only_the_new_export(tmp_path):
    _workspace(tmp_path, ["a.png", "b.png"])
    first = run_teelab("export", "out", "--workspace", "ws", "--format", "yolo", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    before = _files(tmp_path / "out")
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (tmp_path / "victim-dir").mkdir()
    (tmp_path / "victim-dir" / "keep.txt").write_text("precious too")
    label = next((tmp_path / "out").rglob("a.txt"))
    label.unlink()
    os.symlink(victim, label)                       # a link where the export writes
    os.symlink(tmp_path / "victim-dir", tmp_path / "out" / "planted")
    (tmp_path / "out" / "state" / "images" / "train" / "stale.png").write_bytes(b"old")
    with Workspace.open(tmp_path / "ws") as ws, ws.write() as session:
        session.execute(update(Image).where(Image.file_name == "b.png")
                        .values(file_name="b-renamed.png"))

    again = run_teelab("export", "out", "--workspace", "ws", "--format", "yolo", "--force",
                       cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert victim.read_text() == "precious"
    assert (tmp_path / "victim-dir" / "keep.txt").read_text() == "precious too"
    after = _files(tmp_path / "out")
    assert after == sorted(name.replace("b.", "b-renamed.") for name in before), after
    assert not any(p.is_symlink() for p in (tmp_path / "out").rglob("*"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data", "out", "victim-dir",
                                                          "victim.txt", "ws"]
