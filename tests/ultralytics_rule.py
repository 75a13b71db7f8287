"""Where Ultralytics looks for a YOLO dataset's files, by its documented rule, written out
independently of ``labeller.yolo`` so that tests check an export against Ultralytics and
not against teelab's own reader.

The rule (Ultralytics' dataset docs and ``check_det_dataset``): the dataset root is
``path`` when the YAML gives one, a relative ``path`` being taken from the working
directory; without ``path`` it is the YAML's own folder. ``train``/``val``/``test`` are
folders (or lists of folders) under the root; one that does not exist and starts with
``../`` is tried again without it. Images are found recursively, and each image's label
file is its path with the last ``/images/`` replaced by ``/labels/`` and the suffix by
``.txt``.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff"}


def dataset_root(data_yaml: str | Path, data: dict) -> Path:
    if data.get("path"):
        return Path(str(data["path"]))  # relative: from the working directory
    return Path(data_yaml).parent


def split_dirs(data_yaml: str | Path) -> dict[str, list[Path]]:
    """The folders of each split, resolved from the current working directory."""
    data = yaml.safe_load(Path(data_yaml).read_text(encoding="utf-8"))
    root = dataset_root(data_yaml, data)
    found = {}
    for split in ("train", "val", "test"):
        value = data.get(split)
        if not value:
            continue
        dirs = []
        for item in value if isinstance(value, list) else [value]:
            folder = (root / item).resolve()
            if not folder.exists() and str(item).startswith("../"):
                folder = (root / str(item)[3:]).resolve()
            dirs.append(folder)
        found[split] = dirs
    return found


def label_file(image: Path) -> Path:
    images, labels = f"{os.sep}images{os.sep}", f"{os.sep}labels{os.sep}"
    text = str(image)
    head, sep, tail = text.rpartition(images)
    return Path((head + labels + tail) if sep else text).with_suffix(".txt")


def images_and_labels(data_yaml: str | Path) -> dict[str, list[tuple[Path, Path]]]:
    """``(image, label file)`` per split. Raises ``FileNotFoundError`` for a split folder
    that is not there, as Ultralytics stops with "images not found"."""
    result = {}
    for split, dirs in split_dirs(data_yaml).items():
        pairs = []
        for folder in dirs:
            if not folder.is_dir():
                raise FileNotFoundError(f"images not found, missing path {folder}")
            pairs += [(p, label_file(p)) for p in sorted(folder.rglob("*"))
                      if p.suffix.lower() in IMAGE_SUFFIXES]
        result[split] = pairs
    return result


def names(data_yaml: str | Path) -> list[str]:
    """Class names in index order, from a list or a ``{index: name}`` mapping."""
    value = yaml.safe_load(Path(data_yaml).read_text(encoding="utf-8"))["names"]
    if isinstance(value, dict):
        return [value[i] for i in range(len(value))]
    return list(value)
