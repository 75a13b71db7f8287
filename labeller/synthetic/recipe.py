"""A training mix of scene kinds as data: which generators, how many scenes of each.

A recipe is a JSON file::

    {"imgsz": 320,
     "parts": [{"n": 600, "paste_from": "/tmp/cc0-paste", "scenes": ["pile", "touching"],
                "pile_garments": [2, 8], "pile_keep": 0.2},
               {"n": 300, "textures_from": "/tmp/cc0-paste"}]}

Each part is what one ``teelab synth`` call would make (``scenes``, ``paste_from``,
``textures_from``, ``pile_garments``, ``pile_keep``, ``camera`` as its options say). :func:`write_mix` writes all parts into one dataset folder; the images of part ``k``
are ``mix{k}_{i}.jpg``. ``teelab synth OUT --recipe R`` writes one fixed mix, and
``teelab train --fresh R`` a new one every epoch (:class:`FreshScenes`), so that training
never sees the same scene twice.
"""

from __future__ import annotations

import json
import shutil
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from common.errors import TeelabError
from labeller.synthetic.paste import PastePool
from labeller.synthetic.scene import DEFAULT_PILE, PileStyle, ShirtMaker, render_scene
from labeller.synthetic.sprite import GarmentMaker
from labeller.synthetic.textures import TexturePool
from labeller.synthetic.writer import (
    DatasetWriter,
    SynthReport,
    check_scenes,
    plan,
    prepare_out,
    scene_rng,
)

PART_KEYS = {"n", "scenes", "paste_from", "textures_from", "pile_garments", "pile_keep", "camera"}


@dataclass(frozen=True)
class MixPart:
    n: int
    scenes: tuple[str, ...]
    maker: GarmentMaker
    pile: PileStyle
    source: str


@dataclass(frozen=True)
class Recipe:
    imgsz: int
    parts: tuple[MixPart, ...]
    convention: str = "visual"

    @property
    def images(self) -> int:
        return sum(p.n for p in self.parts)


def _part(raw: dict, where: str, base: Path) -> MixPart:
    unknown = set(raw) - PART_KEYS
    if unknown:
        raise TeelabError(f"{where}: unknown key(s) {', '.join(sorted(unknown))}; known: {', '.join(sorted(PART_KEYS))}")
    n = raw.get("n")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise TeelabError(f"{where}: n must be a positive integer, got {n!r}")
    if raw.get("paste_from") and raw.get("textures_from"):
        raise TeelabError(f"{where}: paste_from and textures_from exclude each other")
    maker: GarmentMaker = ShirtMaker()
    source = "synthetic"
    if raw.get("paste_from"):
        maker, source = PastePool.from_path(base / str(raw["paste_from"])), "paste"
    elif raw.get("textures_from"):
        maker = ShirtMaker(TexturePool.from_path(base / str(raw["textures_from"])))
    counts = raw.get("pile_garments", list(DEFAULT_PILE.counts))
    keep = raw.get("pile_keep", DEFAULT_PILE.keep)
    if (not isinstance(counts, list) or len(counts) != 2 or not all(isinstance(c, int) and c > 0 for c in counts)
            or counts[0] > counts[1]):
        raise TeelabError(f"{where}: pile_garments must be [LOW, HIGH], got {counts!r}")
    if not isinstance(keep, int | float) or not 0.0 <= keep <= 1.0:
        raise TeelabError(f"{where}: pile_keep must lie in 0..1, got {keep!r}")
    scenes = raw.get("scenes")
    if scenes is not None and (not isinstance(scenes, list) or not all(isinstance(s, str) for s in scenes)):
        raise TeelabError(f"{where}: scenes must be a list of scene kinds, got {scenes!r}")
    default = ["pile"] if source == "paste" else None
    camera = raw.get("camera", False)
    if not isinstance(camera, bool):
        raise TeelabError(f"{where}: camera must be true or false, got {camera!r}")
    return MixPart(n=n, scenes=tuple(check_scenes(scenes or default)), maker=maker,
                   pile=PileStyle(counts=(counts[0], counts[1]), keep=float(keep), camera=camera),
                   source=source)


def load_recipe(path: Path, imgsz: int | None = None) -> Recipe:
    """Reads and checks a recipe file; paths in it are relative to the file's folder."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise TeelabError(f"{path}: not a readable JSON recipe ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("parts"), list) or not doc["parts"]:
        raise TeelabError(f"{path}: a recipe is an object with a non-empty list \"parts\"")
    size = imgsz or doc.get("imgsz", 640)
    if not isinstance(size, int) or size <= 0 or size % 32:
        raise TeelabError(f"{path}: imgsz must be a positive multiple of 32, got {size!r}")
    parts = tuple(_part(raw if isinstance(raw, dict) else {}, f"{path} part {k + 1}", path.parent)
                  for k, raw in enumerate(doc["parts"]))
    return Recipe(imgsz=size, parts=parts)


def write_mix(out: Path, recipe: Recipe, seed: int, force: bool = False, split: str | None = None,
              progress: bool = False) -> SynthReport:
    """Writes every part of ``recipe`` into the dataset folder ``out`` (byte-identical per seed)."""
    prepare_out(out, force)
    report = SynthReport(out=Path(out))
    writer = DatasetWriter(out, recipe.convention,
                           {"description": "teelab synthetic mix", "generator": "teelab synth --recipe",
                            "seed": int(seed), "imgsz": recipe.imgsz,
                            "parts": [{"n": p.n, "scenes": list(p.scenes), "source": p.source} for p in recipe.parts]},
                           split=split)
    bar = tqdm(total=recipe.images, desc="synth", unit="img", disable=not progress, file=sys.stderr)
    image_id = 0
    for k, part in enumerate(recipe.parts):
        for index in range(part.n):
            kind, state = plan(index, list(part.scenes))
            rng = scene_rng(seed * 1_000 + k, index)
            scene = render_scene(kind, rng, recipe.imgsz, maker=part.maker, first_state=state, pile=part.pile)
            image_id += 1
            report.skipped.extend(writer.add(scene, f"mix{k}_{index:06d}.jpg", image_id))
            report.written += 1
            bar.update()
    bar.close()
    report.annotations = writer.finish()
    return report


class FreshScenes:
    """A new training folder for every epoch: ``folder_for(epoch)`` gives epoch's mix.

    Epoch ``e`` uses seed ``seed + e`` (a resumed run sees the same scenes), all in the
    ``train`` split. While an epoch trains, the next one's folder is written in a thread
    (rendering is numpy and OpenCV, which let the training thread run), into the other of
    two folders under ``root``.
    """

    def __init__(self, recipe: Recipe, root: Path, seed: int) -> None:
        self.recipe, self.root, self.seed = recipe, Path(root), int(seed)
        self._next: tuple[int, threading.Thread, list] | None = None
        self._current: int | None = None  # the epoch whose folder was handed out last

    def _folder(self, epoch: int) -> Path:
        return self.root / ("even" if epoch % 2 == 0 else "odd")

    def _write(self, epoch: int, errors: list) -> None:
        try:
            folder = self._folder(epoch)
            shutil.rmtree(folder, ignore_errors=True)
            write_mix(folder, self.recipe, self.seed + epoch, split="train")
        except Exception as exc:  # handed to the caller of folder_for
            errors.append(exc)

    def folder_for(self, epoch: int) -> Path:
        if epoch == self._current:  # asked again (the run's set-up, then its first epoch)
            return self._folder(epoch)
        if self._next is not None and self._next[0] == epoch:
            _, thread, errors = self._next
            thread.join()
        else:
            errors = []
            self._write(epoch, errors)
        if errors:
            raise errors[0]
        errors_next: list = []
        thread = threading.Thread(target=self._write, args=(epoch + 1, errors_next), daemon=True)
        thread.start()
        self._next, self._current = (epoch + 1, thread, errors_next), epoch
        return self._folder(epoch)
