"""teelab synth on 200 generated scenes: every label exact by construction, checked both on
the scenes in memory (exactly) and on the written COCO files (to a stated slack)."""

from __future__ import annotations

import contextlib
import io
import json
from collections import Counter, defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools import mask as coco_mask
from pycocotools.coco import COCO

from labeller.synthetic import SCENE_KINDS, STATES, generate_dataset
from labeller.synthetic.labels import MAP_BOTTOM, MAP_TOP

N_SCENES = 200
IMGSZ = 256
SEED = 11
# Slack for a decoded polygon: pixels of a part may stick out of its garment's decoded
# polygon by at most this many pixels (both are traced and simplified independently).
SLACK_PX = 1
FOLDED = {"fold-2", "fold-4", "fold-s"}
# pycocotools 2.0 decodes through an __array__ that numpy 2 warns about, once per mask.
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")


def _load(path: Path) -> COCO:
    with contextlib.redirect_stdout(io.StringIO()):  # COCO() prints progress on stdout
        return COCO(str(path))


def _decode(ann: dict, h: int, w: int) -> np.ndarray:
    return coco_mask.decode(coco_mask.merge(coco_mask.frPyObjects(ann["segmentation"], h, w)))


class Observed:
    """What the in-memory checks found while the dataset was written."""

    def __init__(self) -> None:
        self.failures: list[str] = []
        self.layers = Counter()
        self.swapped_garments = 0
        self.folded_garments = 0
        self.scene_kinds = Counter()
        self.states = Counter()

    def __call__(self, index: int, scene) -> None:
        self.scene_kinds[scene.kind] += 1
        layout = scene.layout
        amodal = [layout.amodal(i) for i in range(len(layout.placed))]
        for i, garment in enumerate(scene.garments):
            self.states[garment.state] += 1
            self.layers[garment.layer] += 1
            visible = layout.ids == i + 1
            later = np.zeros_like(visible)
            for mask in amodal[i + 1:]:
                later |= mask
            covered = amodal[i] & ~visible
            if (visible & ~amodal[i]).any():
                self.failures.append(f"{index}/{i}: visible outside its own shape")
            if garment.layer == "occluded" and not (covered.any() and not (covered & ~later).any()):
                self.failures.append(f"{index}/{i}: occluded but not covered by a later garment")
            if garment.layer == "top" and (amodal[i] & later).any():
                self.failures.append(f"{index}/{i}: top but a later garment covers it")
            self._check_conventions(index, i, garment, scene)
        self._check_spacing(index, scene, amodal)
        if (scene.parts["visual"].astype(bool) & (scene.ids == 0)).any():
            self.failures.append(f"{index}: part pixels outside every garment")

    def _check_spacing(self, index: int, scene, amodal: list) -> None:
        """touching and same-color shirts each touch another (at most 3 px apart, none covered);
        gaps keep at least 3 % of the image between any two."""
        if scene.kind not in ("touching", "same-color", "gaps") or len(amodal) < 2:
            return
        side = min(scene.layout.shape)
        for i, mask in enumerate(amodal):
            others = np.zeros_like(mask)
            for j, other in enumerate(amodal):
                if j != i:
                    others |= other
            gap = cv2.distanceTransform((~others).astype(np.uint8), cv2.DIST_L2, 3)[mask].min()
            if scene.kind == "gaps" and gap < 0.03 * side:
                self.failures.append(f"{index}/{i}: gaps scene with only {gap:.1f} px between shirts")
            if scene.kind != "gaps" and not (0 < gap <= 3.0):
                self.failures.append(f"{index}/{i}: {scene.kind} shirt {gap:.1f} px from the nearest")

    def _check_conventions(self, index: int, i: int, garment, scene) -> None:
        seen = scene.ids == i + 1
        visual, actual = scene.parts["visual"][seen], scene.parts["actual"][seen]
        swap = garment.on_top == "hem-half"
        if garment.state in FOLDED:
            self.folded_garments += 1
            folds = [h["fold"] for h in garment.history]
            if "across" not in folds or garment.on_top is None:
                self.failures.append(f"{index}/{i}: {garment.state} without a fold across")
        elif garment.on_top is not None:
            self.failures.append(f"{index}/{i}: {garment.state} has an on_top")
        expected = actual.copy()
        if swap:
            self.swapped_garments += 1
            expected[actual == MAP_TOP] = MAP_BOTTOM
            expected[actual == MAP_BOTTOM] = MAP_TOP
        if not np.array_equal(visual, expected):
            self.failures.append(f"{index}/{i}: visual parts differ from what the fold history says")


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "ds"
    observed = Observed()
    report = generate_dataset(out, N_SCENES, seed=SEED, imgsz=IMGSZ, on_scene=observed)
    return out, report, observed


@pytest.fixture(scope="module")
def cocos(synth):
    out = synth[0]
    return {task: _load(out / f"{task}.json") for task in ("state", "layer", "parts")}


def test_every_task_file_loads_and_lists_the_same_images(synth, cocos):
    out, report, _ = synth
    assert report.written == N_SCENES
    ids = [sorted(c.getImgIds()) for c in cocos.values()]
    assert ids[0] == ids[1] == ids[2] == list(range(1, N_SCENES + 1))
    names = [[img["file_name"] for img in c.dataset["images"]] for c in cocos.values()]
    assert names[0] == names[1] == names[2]
    assert all((out / "images" / name).is_file() for name in names[0])
    for task, coco in cocos.items():
        assert [c["id"] for c in coco.dataset["categories"]] == list(range(1, len(coco.dataset["categories"]) + 1))
        assert report.annotations[task] == len(coco.dataset["annotations"]) > 0


def test_every_polygon_is_inside_the_image_with_three_points(cocos):
    for coco in cocos.values():
        for ann in coco.dataset["annotations"]:
            img = coco.imgs[ann["image_id"]]
            assert ann["segmentation"], ann["id"]
            for poly in ann["segmentation"]:
                xy = np.asarray(poly).reshape(-1, 2)
                assert len(poly) % 2 == 0 and len(xy) >= 3
                assert xy[:, 0].min() >= 0 and xy[:, 0].max() <= img["width"]
                assert xy[:, 1].min() >= 0 and xy[:, 1].max() <= img["height"]


def test_layer_annotations_are_the_state_garments(cocos):
    state, layer = cocos["state"], cocos["layer"]
    table = state.getCatIds(catNms=["table"])[0]
    garments = {a["id"]: a for a in state.dataset["annotations"] if a["category_id"] != table}
    layers = {a["id"]: a for a in layer.dataset["annotations"]}
    assert set(garments) == set(layers)
    for ann_id, ann in layers.items():
        assert ann["segmentation"] == garments[ann_id]["segmentation"]
        assert ann["image_id"] == garments[ann_id]["image_id"]


def test_every_part_lies_inside_its_garment(cocos):
    state, parts = cocos["state"], cocos["parts"]
    table = state.getCatIds(catNms=["table"])[0]
    kernel = np.ones((2 * SLACK_PX + 1,) * 2, np.uint8)
    grown = {}
    checked = 0
    for ann in parts.dataset["annotations"]:
        garment = state.anns[ann["garment_id"]]
        assert garment["image_id"] == ann["image_id"] and garment["category_id"] != table
        img = parts.imgs[ann["image_id"]]
        if garment["id"] not in grown:
            grown[garment["id"]] = cv2.dilate(_decode(garment, img["height"], img["width"]), kernel)
        part = _decode(ann, img["height"], img["width"])
        assert part.any()
        assert not (part & (1 - grown[garment["id"]])).any(), f"part {ann['id']} leaves garment {garment['id']}"
        checked += 1
    assert checked > N_SCENES


def test_no_two_visible_garments_overlap(cocos):
    state = cocos["state"]
    for img_id, anns in state.imgToAnns.items():
        img = state.imgs[img_id]
        total = np.zeros((img["height"], img["width"]), np.int32)
        for ann in anns:
            total += _decode(ann, img["height"], img["width"])
        assert total.max() <= 1, img["file_name"]


def test_layer_labels_follow_what_later_garments_cover(synth):
    _, _, observed = synth
    assert observed.failures == []
    assert observed.layers["top"] > 0 and observed.layers["occluded"] > 0


def test_every_scene_kind_and_state_appears(synth, cocos):
    _, _, observed = synth
    assert set(observed.scene_kinds) == set(SCENE_KINDS)
    assert set(observed.states) == set(STATES)
    state = cocos["state"]
    table = state.getCatIds(catNms=["table"])[0]
    side_views = {img["id"] for img in state.dataset["images"] if img["synth"]["scene"] == "side-view"}
    with_table = {a["image_id"] for a in state.dataset["annotations"] if a["category_id"] == table}
    assert with_table == side_views and side_views


def test_parts_conventions_differ_only_as_the_fold_history_says(synth, tmp_path):
    out, _, observed = synth
    assert observed.swapped_garments > 0 and observed.folded_garments > observed.swapped_garments
    count = 40
    actual_out = tmp_path / "actual"
    generate_dataset(actual_out, count, seed=SEED, imgsz=IMGSZ, parts_convention="actual")
    for name in sorted((actual_out / "images").iterdir()):  # images do not depend on the convention
        assert name.read_bytes() == (out / "images" / name.name).read_bytes()
    visual = json.loads((out / "parts.json").read_text())
    actual = json.loads((actual_out / "parts.json").read_text())
    states = json.loads((out / "state.json").read_text())
    garments = {a["id"]: a for a in states["annotations"]}
    names = {c["id"]: c["name"] for c in visual["categories"]}
    state_names = {c["id"]: c["name"] for c in states["categories"]}
    swap = {"top-half": "bottom-half", "bottom-half": "top-half"}

    def by_garment(doc):
        table = defaultdict(set)
        for ann in doc["annotations"]:
            if ann["image_id"] <= count:
                table[ann["garment_id"]].add((names[ann["category_id"]], json.dumps(ann["segmentation"])))
        return table

    v, a = by_garment(visual), by_garment(actual)
    assert set(v) == set(a)
    differing = 0
    for garment_id, parts in a.items():
        garment = garments[garment_id]
        if garment.get("on_top") == "hem-half":
            assert any(f["fold"] == "across" and f["on_top"] == "hem-half" for f in garment["fold_history"])
            parts = {(swap.get(name, name), seg) for name, seg in parts}
        if v[garment_id] != a[garment_id]:
            differing += 1
            assert state_names[garment["category_id"]] in FOLDED
        assert v[garment_id] == parts, garment_id
    assert differing > 0


def test_same_seed_gives_the_same_bytes(tmp_path):
    first, second, other = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for folder, seed in ((first, 5), (second, 5), (other, 6)):
        generate_dataset(folder, 12, seed=seed, imgsz=IMGSZ)
    files = sorted(p.relative_to(first) for p in first.rglob("*") if p.is_file())
    assert len(files) == 12 + 4  # state, layer, parts and grasp.json
    assert files == sorted(p.relative_to(second) for p in second.rglob("*") if p.is_file())
    for rel in files:
        assert (first / rel).read_bytes() == (second / rel).read_bytes(), rel
    assert (first / "state.json").read_bytes() != (other / "state.json").read_bytes()
    image = Path("images") / "synth_000000.jpg"
    assert (first / image).read_bytes() != (other / image).read_bytes()
