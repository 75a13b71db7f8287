"""Reads the COCO task files of a dataset or predictions folder and turns one image's
annotations into shapes to store, with every problem named (DESIGN sections 3 and 9)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import TeelabError
from common.files import read_json
from labeller import geometry
from labeller.schema import Schema, TaskDef
from model.data import dataset_folder as dsf

# Keys teelab reads itself; any others ride along in ``extra`` and come back on export.
IMAGE_KEYS = {"id", "file_name", "width", "height", "split", "labelled"}
ANNOTATION_KEYS = {"id", "image_id", "category_id", "segmentation", "area", "bbox", "iscrowd",
                   "score", "garment_id", "parent_id", "model_version", dsf.AMODAL_KEY}


@dataclass
class PendingShape:
    """A shape about to be stored: its task, polygon and class, the labels other tasks give
    it, its parent (by id in the source file) and the annotation's keys teelab keeps as is."""

    ref: int | None
    task: str
    rings: geometry.Rings
    class_index: int
    score: float | None = None
    parent_ref: tuple[str, int] | None = None
    labels: dict[str, PendingLabel] = field(default_factory=dict)
    extra: dict = field(default_factory=dict)
    # The file's own area, kept where it gives one: a generator may count the mask's
    # pixels, which the polygon only approximates.
    area: float | None = None
    amodal: geometry.Rings | None = None  # the full outline, where the file gives one


@dataclass
class PendingLabel:
    """Another task's class for a pending shape, with that head's own polygon if it differs."""

    class_index: int
    polygon: geometry.Rings | None = None
    score: float | None = None
    extra: dict = field(default_factory=dict)


@dataclass
class ImageLabels:
    """What the task files say about one image."""

    shapes: list[PendingShape] = field(default_factory=list)
    labelled: dict[str, bool] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)
    extras: dict[str, dict] = field(default_factory=dict)  # task -> unknown image-entry keys


@dataclass
class CocoTask:
    task: str
    images: dict[int, dict]
    by_file: dict[str, dict]
    annotations: dict[int, list[dict]]
    categories: dict[int, str]
    # file name -> why the image cannot be imported from this file (refused by name).
    bad_images: dict[str, str] = field(default_factory=dict)


def _finite(value) -> bool:
    """False where a number in ``value`` is NaN or infinite (JSON's ``Infinity``): stored,
    it would be exported as invalid JSON."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return True


def _parse(task: str, doc, where: str, refused: list[tuple[str, str]]) -> CocoTask:
    """The file's images, annotations and categories. A bad image entry refuses that image
    by name and a bad annotation that annotation; the rest of the file is read."""
    if not isinstance(doc, dict) or not all(isinstance(doc.get(k), list)
                                            for k in ("images", "annotations", "categories")):
        raise TeelabError(f"{where}: not a COCO instances file (images, annotations and "
                          "categories lists)")
    images, by_file, bad, names_by_id = {}, {}, {}, {}
    for position, entry in enumerate(doc["images"]):
        name = entry.get("file_name") if isinstance(entry, dict) else None
        if not isinstance(name, str) or not name:
            refused.append((where, f"image entry {position + 1} has no file_name"))
            continue
        image_id = entry.get("id")
        if not isinstance(image_id, int) or isinstance(image_id, bool):
            bad[name] = f"{where}: its image entry has no integer id"
        elif not _finite(entry):
            bad[name] = f"{where}: its image entry holds a number that is not finite"
        elif image_id in names_by_id:
            # Which annotations belong to which is unknowable: refuse both, by name.
            other = names_by_id[image_id]
            bad[name] = f"{where}: image id {image_id} is also the id of {other}"
            bad.setdefault(other, f"{where}: image id {image_id} is also the id of {name}")
        names_by_id.setdefault(image_id, name)
        by_file[name] = entry
    for name, entry in by_file.items():
        if name not in bad:
            images[entry["id"]] = entry
    categories = {}
    for cat in doc["categories"]:
        if not (isinstance(cat, dict) and isinstance(cat.get("id"), int) and "name" in cat):
            raise TeelabError(f"{where}: a category lacks an integer id or a name")
        categories[cat["id"]] = str(cat["name"])
    annotations: dict[int, list[dict]] = {}
    for position, ann in enumerate(doc["annotations"]):
        if not isinstance(ann, dict):
            refused.append((where, f"annotation {position + 1} is not an object"))
            continue
        image_id = ann.get("image_id")
        label = f"annotation {ann.get('id')!r:.40}"
        if not isinstance(image_id, int) or isinstance(image_id, bool):
            refused.append((where, f"{label}: image_id {image_id!r:.40} is not an integer"))
        elif image_id not in names_by_id:
            refused.append((where, f"{label}: image_id {image_id} names no image"))
        elif image_id in images:
            annotations.setdefault(image_id, []).append(ann)
    return CocoTask(task, images, by_file, annotations, categories, bad)


def read_task_files(schema: Schema, folder: Path, refused: list[tuple[str, str]]) -> dict[str, CocoTask]:
    """Every readable task file in ``folder``; broken ones are added to ``refused`` and left
    out, so that their task counts as unlabelled rather than as negatives."""
    tasks = {}
    for path in sorted(Path(folder).glob("*.json")):
        # grasp.json (synth's grasp truth) is derived from the other tasks, not stored.
        if path.name.startswith(".") or path.name == "export.json" or path.stem == dsf.GRASP_TASK:
            continue
        if path.stem not in schema.names:
            refused.append((path.name, f"task {path.stem!r} is not in the schema "
                                       f"({', '.join(schema.names)})"))
            continue
        try:
            tasks[path.stem] = _parse(path.stem, read_json(path), path.name, refused)
        except TeelabError as exc:
            refused.append((path.name, str(exc).removeprefix(f"{path}: ")))
    if not tasks and not refused:
        raise TeelabError(f"{folder}: no task file (state.json, layer.json, parts.json, ...)")
    return tasks


def task_order(schema: Schema) -> list[TaskDef]:
    """Tasks with their own shapes first (parents before children), then label tasks."""
    done: list[TaskDef] = []
    pending = [t for t in schema.tasks if t.owns_shapes]
    while pending:
        ready = [t for t in pending if t.parent is None or t.parent in {d.name for d in done}]
        if not ready:
            raise TeelabError("the schema's parent tasks form a cycle")
        done += ready
        pending = [t for t in pending if t not in ready]
    return done + [t for t in schema.tasks if not t.owns_shapes]


def _rle_rings(rle: dict, width: int, height: int) -> geometry.Rings:
    """An RLE mask's outline, after checking that it covers exactly this image: its
    ``size`` decides how much pycocotools allocates, and its counts how far it writes."""
    size, counts = rle.get("size"), rle.get("counts")
    if not (isinstance(size, list) and len(size) == 2 and all(type(v) is int for v in size)):
        raise geometry.PolygonError("an RLE mask has no [height, width] size")
    if size != [height, width]:
        raise geometry.PolygonError(f"an RLE mask is {size[1]}x{size[0]}, the image is "
                                    f"{width}x{height}")
    if isinstance(counts, str):
        runs = _compressed_counts(counts)
    elif isinstance(counts, list) and all(type(v) is int for v in counts):
        runs = counts
    else:
        raise geometry.PolygonError("an RLE mask's counts are neither a string nor integers")
    if any(v < 0 for v in runs) or sum(runs) != width * height:
        raise geometry.PolygonError(f"an RLE mask's runs do not add up to {width}x{height}")
    rings = geometry.from_rle({"size": size, "counts": counts}, width, height)
    if not rings:
        raise geometry.PolygonError("an RLE mask is empty")
    return rings


def _compressed_counts(text: str) -> list[int]:
    """The run lengths of pycocotools' compressed RLE string (its ``rleFrString``: 5 bits
    a character from ``0``, a continuation bit, sign-extended, runs after the second
    given as differences), so that they are checked before pycocotools decodes them."""
    runs: list[int] = []
    pos = 0
    while pos < len(text):
        value, shift, more = 0, 0, True
        while more:
            if pos >= len(text):
                raise geometry.PolygonError("an RLE mask's counts string is cut short")
            c = ord(text[pos]) - 48
            if not 0 <= c < 64:
                raise geometry.PolygonError("an RLE mask's counts string has a bad character")
            value |= (c & 0x1F) << shift
            more = bool(c & 0x20)
            pos += 1
            shift += 5
            if not more and c & 0x10:
                value |= -1 << shift
        if len(runs) > 2:
            value += runs[-2]
        runs.append(value)
    return runs


def _rings(ann: dict, width: int, height: int) -> geometry.Rings:
    seg = ann.get("segmentation")
    if isinstance(seg, dict):
        return _rle_rings(seg, width, height)
    box = ann.get("bbox")
    if not seg and isinstance(box, list) and len(box) == 4:
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in box):
            raise geometry.PolygonError(f"bbox {box!r:.60} is not four numbers")
        x, y, w, h = box
        seg = [[x, y, x + w, y, x + w, y + h, x, y + h]]
    return geometry.normalise(seg, width, height)


def shapes_for_image(schema: Schema, tasks: dict[str, CocoTask], file_name: str, width: int,
                     height: int) -> ImageLabels:
    """The image's shapes across all task files, its labelled flags, and its problems."""
    result = ImageLabels()
    by_ref: dict[tuple[str, int], PendingShape] = {}
    for spec in task_order(schema):
        coco = tasks.get(spec.name)
        entry = coco.by_file.get(file_name) if coco else None
        if entry is None:
            continue
        if file_name in coco.bad_images:
            result.problems.append(coco.bad_images[file_name])
            continue
        result.labelled[spec.name] = dsf.is_labelled(entry)
        result.extras[spec.name] = {k: v for k, v in entry.items() if k not in IMAGE_KEYS}
        if (entry.get("width"), entry.get("height")) != (width, height):
            result.problems.append(f"{spec.name}.json gives {entry.get('width')}x"
                                   f"{entry.get('height')}, the file is {width}x{height}")
            continue
        for ann in coco.annotations.get(entry["id"], []):
            where = f"{spec.name}.json annotation {ann.get('id')}"
            problem = _add(spec, coco, ann, result.shapes, by_ref, width, height,
                           () if spec.owns_shapes else schema.task(spec.shapes).classes)
            if problem:
                result.problems.append(f"{where}: {problem}")
    return result


def _add(spec: TaskDef, coco: CocoTask, ann: dict, shapes: list[PendingShape],
         by_ref: dict[tuple[str, int], PendingShape], width: int, height: int,
         owner_classes: tuple[str, ...]) -> str | None:
    ann_id = ann.get("id")
    if not isinstance(ann_id, int) or isinstance(ann_id, bool):
        return "no integer id"
    if not _finite(ann):
        return "holds a number that is not finite (NaN or Infinity)"
    category = ann.get("category_id")
    if not isinstance(category, int) or category not in coco.categories:
        return f"unknown category_id {category!r:.40}"
    name = coco.categories[category]
    if name not in spec.classes:
        return f"unknown class {name!r} for task {spec.name}"
    try:
        rings = _rings(ann, width, height)
        amodal = (geometry.normalise(ann[dsf.AMODAL_KEY], width, height)
                  if spec.owns_shapes and dsf.AMODAL_KEY in ann else None)
    except geometry.PolygonError as exc:
        return str(exc)
    score = ann.get("score") if isinstance(ann.get("score"), int | float) else None
    index = spec.classes.index(name)
    extra = {k: v for k, v in ann.items() if k not in ANNOTATION_KEYS}
    if not spec.owns_shapes:
        target = by_ref.get((spec.shapes, ann_id))
        if target is None:
            return f"no {spec.shapes} annotation has the same id"
        owner = owner_classes[target.class_index]
        if owner in spec.excludes:
            return f"task {spec.name} does not label a {owner}"
        if spec.name in target.labels:
            return "the same id appears twice"
        target.labels[spec.name] = PendingLabel(index, None if rings == target.rings else rings,
                                                score, extra)
        return None
    if (spec.name, ann_id) in by_ref:
        return "the same id appears twice"
    parent_ref = None
    if spec.parent:
        parent = ann.get("garment_id", ann.get("parent_id"))
        if not isinstance(parent, int) or (spec.parent, parent) not in by_ref:
            return f"garment_id {parent!r:.40} names no {spec.parent} annotation of this image"
        parent_ref = (spec.parent, parent)
    shape = PendingShape(ref=ann_id, task=spec.name, rings=rings, class_index=index, score=score,
                         parent_ref=parent_ref, extra=extra,
                         area=float(ann["area"]) if isinstance(ann.get("area"), int | float)
                         and ann["area"] > 0 else None, amodal=amodal)
    shapes.append(shape)
    by_ref[(spec.name, ann_id)] = shape
    return None
