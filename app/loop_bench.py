"""``teelab bench loop``: does the loop pay? The loop measured, round by round.

From a labelled dataset folder DIR:

1. A fixed held-out share of DIR (the images whose name hashes lowest) is set aside as its
   own dataset folder and never imported: every round's model is scored there.
2. The rest is imported without labels into a fresh workspace, the start model becomes its
   active version and pre-annotates it. This start workspace is copied once per queue order,
   so every order begins from the same store.
3. Each round, the queue serves ``per_round`` images in the order, the simulated annotator
   (:mod:`labeller.simulated_annotator`) reviews each against DIR's labels, and the real
   retrain job runs: ``teelab train --workspace W --from-active``, parsed and run as the
   command line does it, gate and pre-annotation after promotion included.
4. After each round: mask mAP50 and mAP50-95 per task of the active model on the held-out
   folder, the annotator's actions per image on the round's images, and the actions per
   image the annotator needs on the held-out images with the active model's proposals
   (a scratch copy of a held-out workspace, so the same images measure every model).

Round 0 is the start model, before any review. The document so far is written to
``OUT/loop.json`` after every round, and held-out scores are kept in
``OUT/heldout-scores.json`` by checkpoint content, so a run stopped half way leaves its
rounds behind and a second run with the same OUT scores no model twice.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import json
import os
import shutil
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from common.errors import TeelabError
from common.files import read_json, write_json_atomic
from common.status import VersionStatus
from labeller.importer import import_source
from labeller.preannotate import preannotate
from labeller.queue import next_image
from labeller.records import image_ids, load_image
from labeller.simulated_annotator import SimulatedAnnotator, read_truth
from labeller.versions import active_model_version, get_model_version, register_model_version
from labeller.workspace import Workspace
from model.checkpoint import checkpoint_paths, copy_checkpoint, read_meta
from model.data import dataset_folder as dsf

START_VERSION = "start"
USER = "simulated"


@dataclass
class LoopSettings:
    data: Path
    rounds: int
    per_round: int
    orders: list[str]
    out: Path
    start_model: Path
    held_out: int
    epochs: int = 10
    batch: int = 8
    lr: float | None = None
    threads: int | None = None
    device: str = "cpu"
    tasks: list[str] | None = None      # default: the data's labelled tasks the model has
    train_args: list[str] = field(default_factory=list)


def hold_out(names: list[str], count: int) -> tuple[list[str], list[str]]:
    """(pool, held out): the ``count`` names with the lowest SHA-1 are held out, so the
    split depends on the names alone, never on their order or on the other images."""
    if not 0 < count < len(names):
        raise TeelabError(f"--held-out {count}: needs 1 to {len(names) - 1} of the "
                          f"{len(names)} images")
    ranked = sorted(names, key=lambda n: hashlib.sha1(n.encode("utf-8")).hexdigest())
    held = set(ranked[:count])
    return sorted(n for n in names if n not in held), sorted(held)


def write_subset(src: Path, names: list[str], out: Path, split: str | None = None) -> Path:
    """A dataset folder of ``src``'s images ``names`` with their labels (all in ``split``
    where given); images are hard links where the file system allows, else copies."""
    wanted = set(names)
    (out / dsf.IMAGES_DIR).mkdir(parents=True, exist_ok=True)
    for task in dsf.find_tasks(src):
        doc = read_json(dsf.task_file(src, task))
        doc["images"] = [{**i, **({"split": split} if split else {})}
                         for i in doc["images"] if i["file_name"] in wanted]
        ids = {i["id"] for i in doc["images"]}
        doc["annotations"] = [a for a in doc["annotations"] if a["image_id"] in ids]
        write_json_atomic(dsf.task_file(out, task), doc)
    for name in names:
        _link(dsf.safe_image_path(src, name), out / dsf.IMAGES_DIR / name)
    return out


def images_only(src: Path, names: list[str], out: Path) -> Path:
    """A plain folder of ``src``'s images ``names``: what an import without labels reads."""
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        _link(dsf.safe_image_path(src, name), out / name)
    return out


def _link(source: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.exists():
        return
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def install_model(ws: Workspace, checkpoint: Path, name: str) -> None:
    """Copies a checkpoint into the workspace and makes it the active version."""
    target = ws.models_dir / name
    copy_checkpoint(Path(checkpoint), target, {"version": name})
    register_model_version(ws, name, checkpoint=target, status=VersionStatus.ACTIVE,
                           metrics=read_meta(target).get("metrics", {}))


def labelled_tasks(data: Path) -> list[str]:
    """The tasks DIR labels on at least one image with at least one annotation."""
    tasks = []
    for task in dsf.check_dataset_folder(data):
        doc = read_json(dsf.task_file(data, task))
        if doc["annotations"] and any(dsf.is_labelled(i) for i in doc["images"]):
            tasks.append(task)
    return tasks


class HeldOut:
    """The held-out images: their dataset folder (for mAP) and a workspace holding them
    without labels (copied for each model, so the annotator's effort is measured on the
    same images every time). Results are kept per checkpoint file."""

    def __init__(self, folder: Path, root: Path, tasks: list[str], device: str) -> None:
        self.folder, self.root, self.tasks, self.device = folder, root, tasks, device
        self.template = root / "heldout-ws"
        self.cache_file = root / "heldout-scores.json"
        self.cache: dict[str, dict] = (read_json(self.cache_file)
                                       if self.cache_file.is_file() else {})
        if not self.template.exists():
            with Workspace.create(self.template) as ws:
                import_source(ws, images_only(folder, _names(folder), root / "heldout-images"),
                              "images")

    def score(self, checkpoint: Path) -> dict:
        key = _content(checkpoint)
        if key not in self.cache:
            self.cache[key] = {"tasks": self._map(checkpoint), **self._effort(checkpoint)}
            write_json_atomic(self.cache_file, self.cache)
        return self.cache[key]

    def _map(self, checkpoint: Path) -> dict:
        from labeller.retrain.publish import evaluate_checkpoint

        imgsz = int(read_meta(checkpoint).get("imgsz") or 640)
        metrics = evaluate_checkpoint(checkpoint, self.folder, self.tasks, imgsz, self.device)
        return {task: {"map50": round(float(m["segm"]["map50"]), 4),
                       "map": round(float(m["segm"]["map"]), 4)}
                for task, m in metrics["tasks"].items() if "segm" in m}

    def _effort(self, checkpoint: Path) -> dict:
        scratch = self.root / "heldout-scratch"
        shutil.rmtree(scratch, ignore_errors=True)
        shutil.copytree(self.template, scratch)
        try:
            with Workspace.open(scratch) as ws:
                install_model(ws, checkpoint, "scored")
                preannotate(ws, "scored", device=self.device, rank=False)
                truths = read_truth(self.folder, ws)
                annotator = SimulatedAnnotator(ws, USER)
                ids = image_ids(ws)
                for image_id in ids:
                    annotator.review(image_id, truths[load_image(ws, image_id).file_name])
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
        return {"heldout_actions_per_image": round(sum(annotator.actions.values()) / len(ids), 3),
                "heldout_drawn_per_image": round(drawn(annotator.actions) / len(ids), 3),
                "heldout_actions": dict(annotator.actions)}


def _content(checkpoint: Path) -> str:
    return hashlib.sha1(checkpoint_paths(checkpoint)[0].read_bytes()).hexdigest()


def _start_afresh_unless_same(out: Path, stamp: dict) -> None:
    """OUT keeps its start workspace and held-out scores only for the same data, split,
    tasks and start model; otherwise it is emptied first."""
    stamp_file = out / "stamp.json"
    if out.is_dir() and any(out.iterdir()):
        if stamp_file.is_file() and read_json(stamp_file) == stamp:
            return
        if not stamp_file.is_file():
            raise TeelabError(f"--out {out}: not empty and not a bench loop folder; give another")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(stamp_file, stamp)


def _names(folder: Path) -> list[str]:
    tasks = dsf.check_dataset_folder(folder)
    return sorted(i["file_name"] for i in read_json(dsf.task_file(folder, tasks[0]))["images"])


def retrain(ws_path: Path, settings: LoopSettings, tasks: list[str]) -> dict:
    """``teelab train --workspace W --from-active ...`` as the command line runs it; its
    ``--json`` result."""
    from app.cli import build_parser, command_module

    argv = ["train", "--workspace", str(ws_path), "--from-active", "--tasks", ",".join(tasks),
            "--epochs", str(settings.epochs), "--batch", str(settings.batch), "--workers", "0",
            "--device", settings.device, "--json", *settings.train_args]
    if settings.lr is not None:
        argv += ["--lr", repr(settings.lr)]
    if settings.threads is not None:
        argv += ["--threads", str(settings.threads)]
    args = build_parser().parse_args(argv)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = command_module("train").run(args)
    if code:
        raise TeelabError(f"the retrain job stopped (exit {code})")
    return json.loads(printed.getvalue().strip().splitlines()[-1])


def review_round(ws: Workspace, order: str, count: int, truths: dict) -> tuple[int, Counter]:
    """The queue serves up to ``count`` images in ``order``; the annotator reviews each.
    Returns how many it reviewed and their actions by kind."""
    annotator = SimulatedAnnotator(ws, USER)
    served = 0
    for _ in range(count):
        image_id = next_image(ws, USER, order)
        if image_id is None:
            break
        annotator.review(image_id, truths[load_image(ws, image_id).file_name])
        served += 1
    return served, annotator.actions


def drawn(actions: Counter | dict) -> int:
    """Polygons the annotator drew (``draw`` and ``redraw``): every true shape costs one
    action whether it is accepted, redrawn or drawn, so the action count alone cannot show
    masks getting better; the polygons a person had to draw can."""
    return actions.get("draw", 0) + actions.get("redraw", 0)


def _row(number: int, reviewed: int, score: dict, actions: Counter | None, served: int,
         promoted: bool, **extra) -> dict:
    return {"round": number, "reviewed": reviewed, "tasks": score["tasks"],
            "actions_per_image": round(sum(actions.values()) / served, 3) if served else None,
            "drawn_per_image": round(drawn(actions) / served, 3) if served else None,
            "actions": dict(actions or {}), "promoted": promoted,
            "heldout_actions_per_image": score["heldout_actions_per_image"],
            "heldout_drawn_per_image": score["heldout_drawn_per_image"],
            "heldout_actions": score["heldout_actions"], **extra}


def run_loop(settings: LoopSettings, log=print) -> dict:
    """Runs every order of ``settings`` and returns ``bench loop --json``'s document."""
    out = Path(settings.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_name(f".{out.name}.lock"), "w") as lock:
        try:  # two runs on one OUT would replace each other's workspaces mid-round
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise TeelabError(f"--out {out}: another bench loop is using it") from None
        return _run_loop(settings, log)


def _run_loop(settings: LoopSettings, log) -> dict:
    from model.threads import apply_thread_policy

    apply_thread_policy(settings.threads)
    data, out = Path(settings.data), Path(settings.out)
    present = labelled_tasks(data)
    model_tasks = [t["name"] for t in read_meta(settings.start_model).get("tasks", [])]
    tasks = settings.tasks or [t for t in model_tasks if t in present]
    if not tasks:
        raise TeelabError(f"{data} labels none of the start model's tasks ({', '.join(model_tasks)})")
    pool, held = hold_out(_names(data), settings.held_out)
    _start_afresh_unless_same(out, {"data": str(data.resolve()), "pool": pool, "held_out": held,
                                    "tasks": tasks, "start_model": _content(settings.start_model)})
    heldout = HeldOut(write_subset(data, held, out / "heldout", split="val"), out, tasks,
                      settings.device)
    start = out / "start-ws"
    if not start.exists():
        log(f"start workspace: {len(pool)} images, held out {len(held)}")
        building = out / "start-ws.partial"
        shutil.rmtree(building, ignore_errors=True)
        with Workspace.create(building) as ws:
            import_source(ws, images_only(data, pool, out / "pool-images"), "images")
            install_model(ws, settings.start_model, START_VERSION)
            preannotate(ws, START_VERSION, device=settings.device)
        building.rename(start)
    start_score = heldout.score(settings.start_model)
    result = {"data": str(data), "start_model": str(settings.start_model), "tasks": tasks,
              "pool": len(pool), "held_out": len(held), "per_round": settings.per_round,
              "epochs": settings.epochs, "orders": {}}
    for order in settings.orders:
        log(f"order {order}")
        result["orders"][order] = rows = []
        run_order(order, start, out / f"order-{order}", settings, tasks, heldout, start_score,
                  log, rows, lambda: write_json_atomic(out / "loop.json", result))
    return result


def run_order(order: str, start: Path, folder: Path, settings: LoopSettings, tasks: list[str],
              heldout: HeldOut, start_score: dict, log, rows: list[dict], saved) -> None:
    """Appends a row per round to ``rows``, calling ``saved()`` after each."""
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(start, folder)
    rows.append(_row(0, 0, start_score, None, 0, False))
    saved()
    reviewed = 0
    with Workspace.open(folder) as ws:
        truths = read_truth(settings.data, ws)
        for number in range(1, settings.rounds + 1):
            began = time.monotonic()
            served, actions = review_round(ws, order, settings.per_round, truths)
            if not served:
                log(f"  {order}: the queue is empty after {reviewed} images")
                break
            reviewed += served
            reviewed_s = time.monotonic() - began
            job = retrain(folder, settings, tasks)
            active = active_model_version(ws)
            score = heldout.score(active.checkpoint_path(ws))
            # The candidate on the held-out split too, so a refusal shows whether the gate
            # kept a better model out (its validation split is the reviewed images' fifth).
            candidate = heldout.score(get_model_version(ws, job["version"]).checkpoint_path(ws))
            rows.append(_row(number, reviewed, score, actions, served, bool(job["promoted"]),
                             version=job["version"], active=active.name, reason=job["reason"],
                             gate_val_images=job["training_set"]["splits"].get("val", 0),
                             candidate={k: candidate[k] for k in ("tasks", "heldout_actions_per_image",
                                                                  "heldout_drawn_per_image")},
                             review_s=round(reviewed_s, 1),
                             round_s=round(time.monotonic() - began, 1)))
            saved()
            log(f"  round {number}: {reviewed} reviewed, {rows[-1]['actions_per_image']} "
                f"actions/image; {job['reason']}")
