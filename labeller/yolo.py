"""YOLO-seg folders: ``data.yaml`` with ``names`` and split folders, ``labels/`` beside
``images/``, one ``class x1 y1 x2 y2 ...`` line per instance in 0..1 coordinates.

``data.yaml`` is read and written with PyYAML's safe loader and dumper, as Ultralytics
reads it, so a class name such as ``yes``, ``null``, ``1`` or ``a: b`` stays a string.
"""

from __future__ import annotations

import math
from pathlib import Path

import yaml

from common.errors import TeelabError

SPLIT_KEYS = ("train", "val", "test")
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png"}
# A data.yaml is a few lines; anything this big is not one.
MAX_YAML_BYTES = 1 << 20


def read_data_yaml(path: Path) -> dict:
    """The file's top-level mapping; ``names`` becomes a list of class names in index order."""
    path = Path(path)
    if not path.is_file():
        raise TeelabError(f"{path}: not a regular file")
    if path.stat().st_size > MAX_YAML_BYTES:
        raise TeelabError(f"{path}: over {MAX_YAML_BYTES // 1024} KiB, not a data.yaml")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise TeelabError(f"{path}: not UTF-8 text") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise TeelabError(f"{path}: malformed YAML{where}") from None
    except RecursionError:  # PyYAML composes nested collections recursively
        raise TeelabError(f"{path}: nested too deeply to be a data.yaml") from None
    if not isinstance(data, dict):
        raise TeelabError(f"{path}: a data.yaml holds one mapping (train:, val:, names:)")
    data["names"] = class_names(data, str(path))
    return data


def class_names(data: dict, where: str) -> list[str]:
    """``names`` as a list or as an ``{index: name}`` mapping, checked against ``nc``."""
    names = data.get("names")
    if isinstance(names, dict):
        try:
            numbered = {int(k): v for k, v in names.items()}
        except (TypeError, ValueError):
            raise TeelabError(f"{where}: names must be numbered 0..n-1") from None
        if sorted(numbered) != list(range(len(numbered))):
            raise TeelabError(f"{where}: names must be numbered 0..n-1")
        names = [numbered[i] for i in range(len(numbered))]
    if not isinstance(names, list) or not names:
        raise TeelabError(f"{where}: no class names (names:)")
    if any(n is None or isinstance(n, dict | list) or str(n) == "" for n in names):
        raise TeelabError(f"{where}: every class name must be a non-empty string")
    nc = data.get("nc")
    if nc is not None and str(nc) != str(len(names)):
        raise TeelabError(f"{where}: nc is {nc} but names lists {len(names)} classes")
    return [str(n) for n in names]


def _split_folder(home: Path, root: Path, value, where: str) -> Path:
    """One split entry resolved under ``root``. As Ultralytics does, an entry starting with
    ``../`` that does not exist is tried again without it, which is how Roboflow's layout
    (``data.yaml`` at the root with ``train: ../train/images``) loads. Only a folder
    inside ``home`` is ever read: an existing one there wins, and an entry that only
    exists outside it is refused by name."""
    if not isinstance(value, str):
        raise TeelabError(f"{where}: a split must name a folder, got {value!r}")
    candidates = [(root / value).resolve()]
    if value.startswith("../"):
        candidates.append((root / value[3:]).resolve())
    inside = [c for c in candidates if c.is_relative_to(home)]
    found = next((c for c in inside if c.exists()), None)
    if found is not None:
        return found
    if inside and not any(c.exists() for c in candidates if c not in inside):
        return inside[0]  # missing: the caller names it
    raise TeelabError(f"{where}: folder {value!r} lies outside the folder")


def split_folders(yaml_path: Path, data: dict | None = None) -> dict[str, list[Path]]:
    """The image folders of each split that ``data.yaml`` names (a folder or a list)."""
    data = read_data_yaml(yaml_path) if data is None else data
    home = yaml_path.parent.resolve()
    root = home
    if data.get("path"):
        base = Path(str(data["path"]))
        root = (base if base.is_absolute() else home / base).resolve()
        # A data.yaml written on another machine names where the folder was there; the
        # folder we were given is where it is now.
        if not root.is_relative_to(home):
            root = home
    folders = {}
    for split in SPLIT_KEYS:
        value = data.get(split)
        if not value:  # ``test:`` left empty, as Ultralytics' own files do
            continue
        values = value if isinstance(value, list) else [value]
        folders[split] = [_split_folder(home, root, v, f"{yaml_path}: {split}") for v in values]
    if not folders:
        raise TeelabError(f"{yaml_path}: names no train, val or test folder")
    return folders


def label_path(image_path: Path) -> Path:
    """Ultralytics' rule: the last ``images`` folder in the path becomes ``labels``."""
    parts = list(image_path.parts)
    for i in range(len(parts) - 1, -1, -1):
        if parts[i] == "images":
            parts[i] = "labels"
            break
    return Path(*parts).with_suffix(".txt")


def read_labels(path: Path, num_classes: int) -> tuple[list[tuple[int, list[float]]], list[str]]:
    """``(class index, normalised flat ring)`` per line, and the problems found."""
    if not path.is_file():
        return [], []
    items, problems = [], []
    for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(),
                                  start=1):
        fields = line.split()
        if not fields:
            continue
        try:
            values = [float(v) for v in fields[1:]]
            cls = int(fields[0])
        except ValueError:
            problems.append(f"{path.name} line {number}: not numbers")
            continue
        if not 0 <= cls < num_classes:
            problems.append(f"{path.name} line {number}: unknown class {cls}")
            continue
        if len(values) == 4:  # a detect box: cx cy w h
            cx, cy, w, h = values
            values = [cx - w / 2, cy - h / 2, cx + w / 2, cy - h / 2, cx + w / 2, cy + h / 2,
                      cx - w / 2, cy + h / 2]
        if len(values) % 2 or len(values) < 6:
            problems.append(f"{path.name} line {number}: a polygon needs at least 3 points")
            continue
        if not all(math.isfinite(v) for v in values):
            problems.append(f"{path.name} line {number}: a coordinate is not finite")
            continue
        items.append((cls, values))
    return items, problems


def merge_rings(rings: list[list[float]]) -> list[float]:
    """One ring from several, each joined to the next by a there-and-back seam at their
    closest points, so a garment cut in two by another stays one instance."""
    merged = [list(zip(rings[0][0::2], rings[0][1::2], strict=True))]
    for ring in rings[1:]:
        points = list(zip(ring[0::2], ring[1::2], strict=True))
        current = merged[-1]
        i, j = min(((i, j) for i in range(len(current)) for j in range(len(points))),
                   key=lambda ij: (current[ij[0]][0] - points[ij[1]][0]) ** 2
                   + (current[ij[0]][1] - points[ij[1]][1]) ** 2)
        rotated = points[j:] + points[:j]
        merged[-1] = current[:i + 1] + rotated + [rotated[0]] + current[i:]
    return [v for point in merged[-1] for v in point]


def label_line(class_index: int, rings: list[list[float]], width: int, height: int) -> str:
    ring = rings[0] if len(rings) == 1 else merge_rings(rings)
    coords = [f"{min(max(v / (width if k % 2 == 0 else height), 0.0), 1.0):.6f}"
              for k, v in enumerate(ring)]
    return f"{class_index} {' '.join(coords)}"


def data_yaml(names: list[str], splits: list[str], root: Path | None = None) -> str:
    """An Ultralytics data.yaml. Without ``root`` it has no ``path`` key, so Ultralytics
    takes the YAML's own folder as the root, from any working directory (a relative
    ``path`` would be read from the working directory)."""
    data: dict = {"path": str(root)} if root is not None else {}
    data.update({split: f"images/{split}" for split in splits})
    data["nc"] = len(names)
    data["names"] = dict(enumerate(names))
    return "# written by teelab export\n" + yaml.safe_dump(data, sort_keys=False,
                                                          allow_unicode=True)
