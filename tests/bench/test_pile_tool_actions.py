"""How many UI actions fix a pile whose model proposals merged two garments, with today's
tools against the pile tools, in a real browser.

Run with ``TEELAB_BENCH=1 .venv/bin/python -m pytest tests/bench/test_pile_tool_actions.py -s``.

Ten synthetic piles; on each, the proposals are the true garments except one touching
pair (a garment and one it lies on), merged by hand into one blob, as the model does.
A scripted annotator fixes each blob until both garments are stored at IoU >= 0.85 of
the truth, and counts its actions (clicks, strokes, keys):

- today's tools: select the blob, Delete, then draw each garment: box-to-mask (C, two
  corners, B, Enter) where GrabCut gets it right, else a polygon (C, one click per point
  of the fewest-point outline that reaches the IoU, Enter);
- the pile tools: select the blob, I, click inside one garment; where a piece still
  misses, that garment is redrawn as above (and counted).

Both run through the same driver on their own copy of the store; the store is read
afterwards to check every garment. Printed: both totals; asserted: every garment
reaches the IoU, and the pile tools need at most half the actions.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field

import cv2
import numpy as np
import pytest

from labeller import geometry
from labeller.grabcut import box_to_mask
from labeller.mask_ops import Frame
from labeller.preannotate import import_predictions
from tests.browser import ui
from tests.browser.conftest import Server, browser, playwright_driver  # noqa: F401
from tests.browser.store_reads import StoreReader, clear_points, garments, mask_of
from tests.conftest import run_teelab

PILES = 10
GOAL_IOU = 0.85
DRAW_IOU = 0.88  # what a drawn outline aims at, so that a click's rounding keeps the goal
WAIT_S = 60.0


@dataclass
class Pair:
    """One pile: its file, the two true garments the blob merged, upper first."""

    file_name: str
    width: int
    height: int
    truths: list[np.ndarray]
    photo_bgr: np.ndarray


@dataclass
class Count:
    actions: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)
    redrawn: int = 0  # garments the pile tools left below the goal, drawn today's way

    def add(self, kind: str) -> None:
        self.actions += 1
        self.by_kind[kind] = self.by_kind.get(kind, 0) + 1


def _single_piece(mask: np.ndarray) -> bool:
    count, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), 8)
    return count > 1 and stats[1:, cv2.CC_STAT_AREA].max() >= 0.97 * mask.sum()


def _pick_pairs(data) -> tuple[list[Pair], dict]:
    """The first PILES images with a garment lying on another (both in one visible piece),
    and the predictions document with that pair merged."""
    docs = {t: json.loads((data / f"{t}.json").read_text()) for t in ("state", "layer")}
    layer_of = {a["id"]: a["category_id"] for a in docs["layer"]["annotations"]}
    pairs, merged_ids, blobs = [], set(), []
    for image in docs["state"]["images"]:
        if len(pairs) == PILES:
            break
        w, h = image["width"], image["height"]
        anns = [a for a in docs["state"]["annotations"] if a["image_id"] == image["id"]]
        masks = {a["id"]: geometry.rasterize(a["segmentation"], h, w) for a in anns}
        fulls = {a["id"]: geometry.rasterize(a.get("amodal_segmentation") or a["segmentation"],
                                             h, w) for a in anns}
        for upper in anns:
            lower = next((a for a in anns if a is not upper and layer_of[a["id"]] == 2
                          and (fulls[a["id"]] & masks[upper["id"]]).sum() > 200
                          and _single_piece(masks[a["id"]]) and _single_piece(masks[upper["id"]])
                          and masks[a["id"]].sum() > 0.02 * w * h
                          and _single_piece(masks[a["id"]] | masks[upper["id"]])), None)
            if lower is not None:
                break
        else:
            continue
        photo = cv2.imread(str(data / "images" / image["file_name"]))
        pairs.append(Pair(image["file_name"], w, h, [masks[upper["id"]], masks[lower["id"]]],
                          photo))
        merged_ids |= {upper["id"], lower["id"]}
        blob = Frame(0, 0, w, h).rings(masks[upper["id"]] | masks[lower["id"]])
        blobs.append({**upper, "id": upper["id"], "segmentation": blob})
    assert len(pairs) == PILES, f"only {len(pairs)} usable piles in {data}"
    kept = {p.file_name for p in pairs}
    ids = {i["id"] for i in docs["state"]["images"] if i["file_name"] in kept}
    predictions = {}
    for task, doc in docs.items():
        anns = [a for a in doc["annotations"] if a["image_id"] in ids and a["id"] not in merged_ids]
        if task == "state":
            anns += blobs
        else:
            anns += [{**b, "category_id": 1} for b in blobs]  # the blob calls itself top
        for ann in anns:
            ann.pop("amodal_segmentation", None)  # a model knows no full outline
            ann["score"] = 0.9
        predictions[task] = {**doc, "images": [i for i in doc["images"] if i["id"] in ids],
                             "annotations": anns}
    return pairs, predictions


@pytest.fixture(scope="module")
def piles(tmp_path_factory):
    root = tmp_path_factory.mktemp("pile-actions")
    made = run_teelab("synth", root / "data", "--n", "30", "--seed", "3", "--scenes", "pile")
    assert made.returncode == 0, made.stderr
    pairs, predictions = _pick_pairs(root / "data")
    folder = root / "predictions"
    (folder / "images").mkdir(parents=True)
    for task, doc in predictions.items():
        (folder / f"{task}.json").write_text(json.dumps(doc))
    for pair in pairs:
        shutil.copy(root / "data" / "images" / pair.file_name, folder / "images")
    workspaces = {}
    for name in ("today", "pile-tools"):
        workspace = root / name
        landed = run_teelab("import", folder / "images", "--workspace", workspace,
                            "--format", "images")
        assert landed.returncode == 0, landed.stderr
        store = StoreReader(workspace)
        report = import_predictions(store.ws, folder, "merging-model")
        assert report.stored == PILES, report.to_json()
        store.close()
        workspaces[name] = workspace
    return pairs, workspaces


def _outline(mask: np.ndarray) -> np.ndarray:
    """The fewest-point polygon of ``mask`` that still reaches DRAW_IOU."""
    contour = max(cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_NONE)[0], key=cv2.contourArea)
    best = contour.reshape(-1, 2).astype(np.float64)
    for epsilon in np.arange(1.0, 40.0, 0.5):
        ring = cv2.approxPolyDP(contour, float(epsilon), True).reshape(-1, 2).astype(np.float64)
        drawn = geometry.rasterize([ring.reshape(-1).tolist()], *mask.shape)
        if len(ring) < 3 or geometry.mask_iou(drawn, mask) < DRAW_IOU:
            break
        best = ring
    return best


def _box(mask: np.ndarray) -> tuple[float, float, float, float]:
    ys, xs = np.nonzero(mask)
    margin = 0.08 * max(xs.max() - xs.min(), ys.max() - ys.min())
    return (max(0.0, xs.min() - margin), max(0.0, ys.min() - margin),
            min(mask.shape[1] - 1.0, xs.max() + margin), min(mask.shape[0] - 1.0, ys.max() + margin))


def _draw(page, screen, store, image_id, pair: Pair, truth: np.ndarray, count: Count) -> None:
    """Today's way to add a garment: box-to-mask where GrabCut gets it, else a polygon."""
    known = {s.id for s in store.image(image_id).shapes}
    box = _box(truth)
    grabbed = box_to_mask(pair.photo_bgr, box)
    points = [(box[0], box[1]), (box[2], box[3])] if geometry.mask_iou(grabbed, truth) >= \
        DRAW_IOU else [tuple(p) for p in _outline(truth)]
    ui.press(page, "c")
    count.add("keys")
    ui.wait_text(page, "New shape")
    for n, point in enumerate(points, start=1):
        page.mouse.click(*screen.to_screen(*point))
        count.add("clicks")
        ui.wait_text(page, rf"\b{n} point\(s\)")
    if len(points) == 2:
        ui.press(page, "b")
        count.add("keys")
        ui.wait_text(page, r"\b([3-9]|\d{2,}) point\(s\)")
    ui.press(page, "Enter")
    count.add("keys")
    store.wait_for(image_id, lambda r: {s.id for s in r.shapes} - known != set(),
                   timeout_s=WAIT_S)


def _best(record, truth: np.ndarray) -> float:
    return max((geometry.mask_iou(mask_of(g, record.width, record.height), truth)
                for g in garments(record)), default=0.0)


def _blob(record, pair: Pair):
    """The proposal that covers both garments."""
    union = pair.truths[0] | pair.truths[1]
    return max(garments(record), key=lambda g: geometry.mask_iou(
        mask_of(g, record.width, record.height), union))


def _select_blob(page, screen, store, image_id, pair: Pair, count: Count):
    """Clicks the merged blob (one click) and waits until the panel names it; returns
    (the record before the fix, the blob)."""
    record = store.image(image_id)
    blob = _blob(record, pair)
    page.mouse.click(*screen.to_screen(*clear_points(record)[blob.id][:2]))
    count.add("clicks")
    ui.wait_text(page, rf"Shape #{blob.id}\b")
    return record, blob


def _today(page, screen, store, image_id, pair: Pair, count: Count) -> None:
    _, blob = _select_blob(page, screen, store, image_id, pair, count)
    ui.press(page, "Delete")
    count.add("keys")
    store.wait_for(image_id, lambda r: r.shape(blob.id).rejected, timeout_s=WAIT_S)
    for truth in pair.truths:
        _draw(page, screen, store, image_id, pair, truth, count)


def _pile_tools(page, screen, store, image_id, pair: Pair, count: Count) -> None:
    record, _ = _select_blob(page, screen, store, image_id, pair, count)
    ui.press(page, "i")
    count.add("keys")
    ui.wait_text(page, "Separate tool")  # the mode is on before the click that seeds it
    depth = cv2.distanceTransform(pair.truths[0].astype(np.uint8), cv2.DIST_L2, 5)
    row, col = np.unravel_index(int(np.argmax(depth)), depth.shape)
    page.mouse.click(*screen.to_screen(float(col), float(row)))
    count.add("clicks")
    after = store.wait_for(image_id, lambda r: len(garments(r)) > len(garments(record)),
                           timeout_s=WAIT_S)
    for truth in pair.truths:  # a piece that still misses: redraw that garment
        if _best(after, truth) < GOAL_IOU:
            count.redrawn += 1
            _draw(page, screen, store, image_id, pair, truth, count)


@pytest.mark.parametrize("way", ["today", "pile-tools"])
def test_count_actions_to_fix_merged_proposals(way, piles, browser):  # noqa: F811
    pairs, workspaces = piles
    server = Server(workspaces[way])
    server.wait_ready()
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    store = StoreReader(workspaces[way])
    count = Count()
    try:
        ui.sign_in(page, server.url, "scripted")
        by_name = {store.image(i).file_name: i for i in store.image_ids()}
        for pair in pairs:
            image_id = by_name[pair.file_name]
            ui.close_notifications(page)
            ui.open_image(page, image_id)
            screen, _, _ = ui.measure_image(page, pair.width, pair.height)
            fix = _today if way == "today" else _pile_tools
            fix(page, screen, store, image_id, pair, count)
            record = store.image(image_id)
            for truth in pair.truths:
                assert _best(record, truth) >= GOAL_IOU, (way, pair.file_name)
    finally:
        context.close()
        server.stop()
        store.close()
    _RESULTS[way] = count
    print(f"\n[pile actions] {way}: {count.actions} actions on {PILES} piles "
          f"({count.actions / PILES:.1f} per pile; {count.by_kind}; "
          f"{count.redrawn} garments redrawn)")
    if len(_RESULTS) == 2:
        today, tools = _RESULTS["today"].actions, _RESULTS["pile-tools"].actions
        print(f"[pile actions] pile tools / today: {tools / today:.2f}")
        assert tools <= today / 2


_RESULTS: dict[str, Count] = {}
