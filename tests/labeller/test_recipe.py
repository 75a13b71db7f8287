"""Training mixes as recipes: `teelab synth --recipe` and `teelab train --fresh`."""

from __future__ import annotations

import json

import pytest

from common.errors import TeelabError
from labeller.synthetic.recipe import FreshScenes, load_recipe, write_mix
from model.data.dataset_folder import image_split
from tests.conftest import REPO, run_teelab

pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")
DEMO = "../../static/demo"  # relative to the recipe's folder, as a user would write it


def _recipe(folder, parts, imgsz=64):
    path = folder / "mix.json"
    path.write_text(json.dumps({"imgsz": imgsz, "parts": parts}))
    return path


@pytest.fixture
def mix_file(tmp_path):
    folder = tmp_path / "a" / "b"
    folder.mkdir(parents=True)
    (folder / "../../static").mkdir()
    (folder / "../../static/demo").symlink_to(REPO / "static" / "demo")
    return _recipe(folder, [{"n": 3, "paste_from": DEMO, "pile_garments": [2, 3], "pile_keep": 0.3},
                            {"n": 2, "scenes": ["single"]},
                            {"n": 2, "textures_from": DEMO, "scenes": ["gaps"]}])


def test_a_mix_writes_every_part_the_same_bytes_per_seed(mix_file, tmp_path):
    recipe = load_recipe(mix_file)
    assert [p.source for p in recipe.parts] == ["paste", "synthetic", "synthetic"]
    first = write_mix(tmp_path / "one", recipe, seed=4)
    write_mix(tmp_path / "two", recipe, seed=4)
    other = write_mix(tmp_path / "three", recipe, seed=5)
    assert first.written == 7
    names = sorted(p.name for p in (tmp_path / "one" / "images").iterdir())
    assert names[:3] == ["mix0_000000.jpg", "mix0_000001.jpg", "mix0_000002.jpg"] and names[-1] == "mix2_000001.jpg"
    assert (tmp_path / "one/state.json").read_bytes() == (tmp_path / "two/state.json").read_bytes()
    assert (tmp_path / "one/state.json").read_bytes() != (tmp_path / "three/state.json").read_bytes()
    assert other.written == 7
    state = json.loads((tmp_path / "one/state.json").read_text())
    paste = [a for a in state["annotations"] if a["source"].startswith("paste:")]
    assert paste and {a["image_id"] for a in paste} <= {1, 2, 3}  # only the paste part's images


@pytest.mark.parametrize("part, fragment", [
    ({"n": 0}, "n must be a positive integer"),
    ({"n": 2, "colour": "red"}, "unknown key(s) colour"),
    ({"n": 2, "pile_garments": [5, 2]}, "pile_garments must be [LOW, HIGH]"),
    ({"n": 2, "scenes": ["heap"]}, "unknown scene kind(s) heap"),
])
def test_a_bad_recipe_is_refused_by_name(tmp_path, part, fragment):
    path = _recipe(tmp_path, [part])
    with pytest.raises(TeelabError) as caught:
        load_recipe(path)
    assert fragment in str(caught.value) and "\n" not in str(caught.value)


def test_the_command_line_says_a_recipe_is_bad_in_one_line(tmp_path):
    _recipe(tmp_path, [{"n": 2, "colour": "red"}])
    fragment = "unknown key(s) colour"
    result = run_teelab("synth", "out", "--recipe", "mix.json", cwd=tmp_path)
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert result.stderr.startswith("teelab: error: ") and fragment in result.stderr


def test_fresh_scenes_give_each_epoch_its_own_mix(mix_file, tmp_path):
    fresh = FreshScenes(load_recipe(mix_file), tmp_path / "fresh", seed=1)
    epoch0 = fresh.folder_for(0)
    first = (epoch0 / "state.json").read_bytes()
    written = (epoch0 / "state.json").stat().st_mtime_ns
    # Asked again for the same epoch (train's set-up, then its first epoch): the same folder,
    # not written again while the next epoch's mix is being written beside it.
    assert fresh.folder_for(0) == epoch0 and (epoch0 / "state.json").stat().st_mtime_ns == written
    epoch1 = fresh.folder_for(1)  # written in the background while epoch 0 "trained"
    assert epoch1 != epoch0 and (epoch1 / "state.json").read_bytes() != first
    images = json.loads((epoch1 / "state.json").read_text())["images"]
    assert {img["split"] for img in images} == {"train"}


@pytest.mark.slow
def test_train_fresh_trains_each_epoch_on_new_scenes_and_validates_on_data(mix_file, tmp_path):
    val = tmp_path / "val"
    assert run_teelab("synth", str(val), "--n", "6", "--imgsz", "64", "--scenes", "single").returncode == 0
    # As with real photos, --data labels no parts; the mix does, so parts train from the mix.
    (val / "parts.json").unlink()
    result = run_teelab("train", "--data", "val", "--fresh", str(mix_file), "--imgsz", "64", "--epochs", "2",
                        "--batch", "4", "--workers", "0", "--threads", "1", "--augment", "off",
                        "--no-parts-crops", "--val-images", "0", "--out", "run", cwd=tmp_path,
                        env={"OMP_NUM_THREADS": "1"})
    assert result.returncode == 0, result.stderr[-2000:]
    rows = [json.loads(line) for line in (tmp_path / "run/metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2] and all("val" in r for r in rows)
    assert all(sorted(r["val"]) == ["layer", "state"] for r in rows)  # parts: nothing to score
    assert all(r["loss"]["parts"]["seg"] > 0 and r["loss"]["parts"]["cls"] > 0 for r in rows)
    meta = json.loads((tmp_path / "run/best.json").read_text())
    # Each epoch trains on the 7 fresh scenes beside --data's own train images.
    fixed = sum(image_split(img) == "train" for img in json.loads((val / "state.json").read_text())["images"])
    last = json.loads((tmp_path / "run/last.json").read_text())
    assert last["run"]["steps"] == 2 * ((7 + fixed) // 4)
    assert meta["train"]["fresh"] == str(mix_file)
    assert meta["data"]["tasks"] == ["layer", "state", "parts"]
    assert (tmp_path / "run/fresh/even/state.json").is_file() and (tmp_path / "run/fresh/odd/state.json").is_file()
