"""``teelab experiment geometry``: shared garment geometry against the paper's separate branches.

Two runs of :func:`model.train.loop.train` under the same settings, on the same data and from
the same weights, that differ only in the branches:

- ``separate``: each task its own neck and head (the paper's model; with ``--weights``
  the checkpoint's branches as they are);
- ``shared``: the tasks of ``group`` (``state,layer``) on one shared-geometry branch
  (:mod:`model.net.shared_geometry`; from ``--weights`` it starts from the first task's neck,
  boxes and masks, each task keeping its class branch).

Each run's ``best`` is scored on the data's val split and on every ``--score`` folder (all
of its images: folders never trained on, such as the pile benchmark); the shared arm a
second time with each task's own NMS (``scores_own_nms``), to show what keeping the first
task's anchors for the whole group (the Predictor's default) changes. With ``parallel``
the two runs train at the same time in two processes, so that on a shared machine they
see the same load. Each run's wall and CPU seconds are recorded. Everything lands in
``OUT/results.json`` and ``OUT/report.md`` (:mod:`model.train.experiment_geometry_report`).
"""

from __future__ import annotations

import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from common.errors import TeelabError
from model.checkpoint import load_checkpoint, read_meta, task_specs
from model.data import dataset_folder as df
from model.data.data_index import specs_from_folder
from model.eval.bench import machine_description
from model.net.shared_geometry import check_groups
from model.train.distributed import pick_device
from model.train.experiment import data_summary, write_results
from model.train.loop import TrainConfig, train
from model.train.trainer_parts import score_model

ARMS = ("separate", "shared")


@dataclass
class GeometryConfig:
    data: Path
    out: Path
    group: list[str] = field(default_factory=lambda: ["state", "layer"])
    weights: Path | None = None  # both runs start here; None: from scratch
    score: list[Path] = field(default_factory=list)  # folders scored on all their images
    tasks: list[str] | None = None  # default: every task file of the data
    epochs: int = 3
    imgsz: int = 320
    batch: int = 8
    lr: float | None = None
    scale: str = "n"
    augment: str = "default"
    workers: int = 0
    threads: int | None = 1
    device: str | None = None
    seed: int = 0
    val_images: int | None = 32
    max_steps: int | None = None
    parallel: bool = False

    def to_json(self) -> dict:
        return {k: ([str(p) for p in v] if k == "score" else str(v) if isinstance(v, Path) else v)
                for k, v in asdict(self).items()}


def arm_config(config: GeometryConfig, arm: str) -> TrainConfig:
    """The training run of one arm; the two differ only in ``shared_geometry``."""
    return TrainConfig(
        data=config.data, out=Path(config.out) / arm, tasks=config.tasks, scale=config.scale,
        imgsz=config.imgsz, epochs=config.epochs, batch=config.batch, lr=config.lr,
        workers=config.workers, seed=config.seed, weights=config.weights, device=config.device,
        augment=config.augment, parts_crops=False, val_images=config.val_images,
        threads=config.threads, max_steps=config.max_steps,
        shared_geometry=[list(config.group)] if arm == "shared" else [])


def run_arm(train_config: TrainConfig, score: list[Path]) -> dict:
    """Trains one arm, then scores its best on the val split and on each ``score`` folder.

    Module-level so that a spawned process can run it; returns plain JSON."""
    cpu_start, started = time.process_time(), time.monotonic()
    result = train(train_config)
    if result.interrupted:
        raise KeyboardInterrupt
    cpu_train, wall_train = time.process_time() - cpu_start, time.monotonic() - started
    model, meta = load_checkpoint(result.best)
    tasks = list(model.specs)
    device = str(pick_device(train_config.device))
    scores, own_nms = {}, {}
    for folder in score:
        present = [t for t in tasks if t in df.check_dataset_folder(folder)]
        scores[str(folder)] = score_model(model, present, folder, train_config.imgsz, device,
                                          split=None)
        if model.shared_geometry:  # the same weights, each task choosing its own anchors
            own_nms[str(folder)] = score_model(model, present, folder, train_config.imgsz, device,
                                               split=None, shared_shapes=False)
    return {"epochs": result.epochs_done, "steps": meta.get("run", {}).get("steps"),
            "seconds": round(wall_train, 1), "cpu_seconds": round(cpu_train, 1),
            "shared_geometry": meta.get("shared_geometry", []), "val": result.metrics,
            "scores": scores, "scores_own_nms": own_nms, "best": str(result.best)}


class GeometryExperiment:
    def __init__(self, config: GeometryConfig) -> None:
        self.config = config
        found = df.check_dataset_folder(config.data)
        for folder in config.score:
            df.check_dataset_folder(folder)
        meta = read_meta(config.weights) if config.weights else {}
        if meta.get("shared_geometry"):
            raise TeelabError(f"{config.weights}: already shares geometry; the separate arm needs "
                              "a checkpoint with separate branches")
        specs = {spec.name: spec for spec in task_specs(meta)} if meta else {}
        specs.update({spec.name: spec for spec in specs_from_folder(config.data, config.tasks)})
        check_groups([list(config.group)], specs)
        missing = [task for task in config.group if task not in found]
        if missing:
            raise TeelabError(f"{config.data}: no task file for {', '.join(missing)}; both arms "
                              "must train the tasks that share geometry")
        self.tasks = config.tasks or list(found)

    def run(self) -> dict:
        config = self.config
        started = time.monotonic()
        Path(config.out).mkdir(parents=True, exist_ok=True)
        results: dict = {"config": config.to_json(), "arms": {},
                         "data": data_summary(config.data, self.tasks),
                         "machine": machine_description(str(pick_device(config.device))),
                         "started": datetime.now(UTC).isoformat(timespec="seconds"),
                         "load_before": os.getloadavg()}
        jobs = {arm: arm_config(config, arm) for arm in ARMS}
        if config.parallel:
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=len(ARMS), mp_context=context) as pool:
                futures = {arm: pool.submit(run_arm, job, list(config.score)) for arm, job in jobs.items()}
                results["arms"] = {arm: future.result() for arm, future in futures.items()}
        else:
            results["arms"] = {arm: run_arm(job, list(config.score)) for arm, job in jobs.items()}
        results["load_after"] = os.getloadavg()
        results["seconds"] = round(time.monotonic() - started, 1)
        return results


def run_geometry(config: GeometryConfig) -> dict:
    """Runs both arms, writes ``results.json`` and ``report.md``; returns the results."""
    from model.train.experiment_geometry_report import write_report

    results = GeometryExperiment(config).run()
    write_results(Path(config.out), results, write_report(results))
    return results
