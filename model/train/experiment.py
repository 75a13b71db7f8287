"""``teelab experiment paper``: the seed paper's comparisons, re-run on any dataset folder.

Runs, each trained with :func:`model.train.loop.train` under the same settings and scored on
the val split (mask mAP, box mAP for tasks without masks):

- ``single-<task>``: each task alone (hyctas head);
- ``mtl-hyctas`` and ``mtl-yolov8``: all tasks in one model, with either head;
- ``lw``: the single-task models composed into one (the backbone of the first task's,
  each task's own neck and head; :func:`model.compose.compose`), scored without any
  further training;
- ``main`` (all tasks but the auxiliary one), then fine-tuned for a third of the epochs
  twice from the same weights: on the main tasks only (``main-ft``), and with the
  auxiliary task's branch added (``main-ft-aux``, :func:`model.compose.add_task`).

Speed (Table III) comes from :func:`model.eval.bench.run_bench` on random input. Everything
lands in ``OUT/results.json`` and ``OUT/report.md`` (see :mod:`model.train.experiment_report`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path

from tqdm import tqdm

from common.errors import TeelabError
from common.files import read_json, write_json_atomic
from model.checkpoint import save_checkpoint
from model.compose import compose
from model.data import dataset_folder as df
from model.data.data_index import specs_from_folder
from model.eval.bench import machine_description, run_bench
from model.eval.flops import count_model
from model.net.build import build_model
from model.train.distributed import pick_device
from model.train.loop import TrainConfig, train
from model.train.trainer_parts import score_model


@dataclass
class ExperimentConfig:
    data: Path
    out: Path
    epochs: int = 30
    imgsz: int = 320
    batch: int = 8
    scale: str = "n"
    tasks: list[str] | None = None  # default: every task file of the data
    auxiliary: str = "layer"  # the task added to the others in Table V
    augment: str = "default"
    workers: int = 2
    threads: int | None = None
    device: str | None = None
    seed: int = 0
    bench_repeats: int = 5
    max_steps: int | None = None  # per training run (tests)

    def to_json(self) -> dict:
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(self).items()}


PAPER_TASKS = ("state", "layer", "parts")  # the seed paper's order: garments first


def schema_rank(task: str) -> tuple[int, str]:
    return (PAPER_TASKS.index(task) if task in PAPER_TASKS else len(PAPER_TASKS), task)


def mask_scores(report: dict) -> dict[str, dict[str, float]]:
    """``{task: {"map50", "map", "kind"}}``: mask mAP, or box mAP where a task has no masks."""
    scores = {}
    for task, entry in report.get("tasks", {}).items():
        kind = "segm" if "segm" in entry else "bbox"
        scores[task] = {"map50": entry[kind]["map50"], "map": entry[kind]["map"], "kind": kind}
    return scores


def data_summary(data: Path, tasks: list[str]) -> dict:
    """Image counts per split and instance counts per task, as the report states them."""
    summary: dict = {"folder": str(data), "tasks": {}}
    for task in tasks:
        doc = read_json(df.task_file(data, task))
        splits: dict[str, int] = {}
        for image in doc.get("images", []):
            splits[df.image_split(image)] = splits.get(df.image_split(image), 0) + 1
        summary["tasks"][task] = {"images": splits, "instances": len(doc.get("annotations", []))}
    summary["images"] = next(iter(summary["tasks"].values()))["images"] if tasks else {}
    return summary


class PaperExperiment:
    """One call of :func:`run_paper`; each ``_train`` or ``_score`` adds to ``results``."""

    def __init__(self, config: ExperimentConfig) -> None:
        self.config = config
        self.out = Path(config.out)
        found = df.check_dataset_folder(config.data)
        self.tasks = config.tasks or sorted(found, key=schema_rank)
        missing = [t for t in self.tasks if t not in found]
        if missing:
            raise TeelabError(f"{config.data}: no task file for {', '.join(missing)} "
                              f"(found: {', '.join(found)})")
        if len(self.tasks) < 2:
            raise TeelabError("experiment paper needs at least two tasks to compare")
        self.specs = specs_from_folder(config.data, self.tasks)
        self.device = str(pick_device(config.device))
        aux = config.auxiliary if config.auxiliary in self.tasks else self.tasks[-1]
        self.auxiliary, self.main = aux, [t for t in self.tasks if t != aux]
        self.results: dict = {"runs": {}, "config": config.to_json()}

    def plan(self) -> list[tuple[str, dict]]:
        """(run name, TrainConfig changes) in the order they run."""
        ft_epochs = max(1, self.config.epochs // 3)
        runs = [(f"single-{t}", {"tasks": [t]}) for t in self.tasks]
        runs += [("mtl-hyctas", {"tasks": self.tasks}),
                 ("mtl-yolov8", {"tasks": self.tasks, "head": "yolov8"}),
                 ("main", {"tasks": self.main})]
        main_best = self.out / "main" / "best"
        runs += [("main-ft", {"tasks": self.main, "weights": main_best, "epochs": ft_epochs}),
                 ("main-ft-aux", {"tasks": [*self.main, self.auxiliary], "weights": main_best,
                                  "epochs": ft_epochs})]
        return runs

    def run(self) -> dict:
        started = time.monotonic()
        self.out.mkdir(parents=True, exist_ok=True)
        self.results["data"] = data_summary(self.config.data, self.tasks)
        self.results["machine"] = machine_description(self.device)
        self.results["started"] = datetime.now(UTC).isoformat(timespec="seconds")
        plan = self.plan()
        with tqdm(total=len(plan) + 2, desc="experiment", unit="step") as bar:
            for name, changes in plan:
                bar.set_postfix_str(name)
                self._train(name, changes)
                bar.update()
                if name == f"single-{self.tasks[-1]}":
                    self._score_lw()
            bar.set_postfix_str("bench")
            self._costs_and_speed()
            bar.update()
        self.results["seconds"] = round(time.monotonic() - started, 1)
        return self.results

    def _train(self, name: str, changes: dict) -> None:
        config = self.config
        settings = dict(data=config.data, out=self.out / name, head="hyctas", scale=config.scale,
                        imgsz=config.imgsz, epochs=config.epochs, batch=config.batch,
                        workers=config.workers, seed=config.seed, device=config.device,
                        augment=config.augment, threads=config.threads,
                        max_steps=config.max_steps, parts_crops=False)
        settings.update(changes)
        settings["val_every"] = settings["epochs"]  # scored once, after the last epoch
        result = train(TrainConfig(**settings))
        if result.interrupted:
            raise KeyboardInterrupt
        self.results["runs"][name] = {"tasks": settings["tasks"], "head": settings["head"],
                                      "epochs": result.epochs_done,
                                      "seconds": round(result.seconds, 1),
                                      "scores": mask_scores(result.metrics)}

    def _score_lw(self) -> None:
        """The single-task checkpoints composed into one model, scored as they are."""
        started = time.monotonic()
        sources = [self.out / f"single-{t}" / "best" for t in self.tasks]
        model = compose(sources, backbone_from=sources[0])
        save_checkpoint(model, self.out / "lw", {"imgsz": self.config.imgsz,
                                                 "parent": str(sources[0]),
                                                 "data": {"folder": str(self.config.data)}})
        report = score_model(model, self.tasks, self.config.data, self.config.imgsz, self.device)
        self.results["runs"]["lw"] = {"tasks": self.tasks, "head": "hyctas", "epochs": 0,
                                      "seconds": round(time.monotonic() - started, 1),
                                      "backbone_from": f"single-{self.tasks[0]}",
                                      "scores": mask_scores(report)}

    def _costs_and_speed(self) -> None:
        config = self.config
        costs = {}
        for head in ("hyctas", "yolov8"):
            multi = count_model(build_model(self.specs, config.scale, head), config.imgsz)
            singles = [count_model(build_model([spec], config.scale, head), config.imgsz)
                       for spec in self.specs]
            costs[head] = {"mtl": {"params": multi.params, "gflops": multi.gflops},
                           "singles": {"params": sum(c.params for c in singles),
                                       "gflops": sum(c.gflops for c in singles)}}
        self.results["costs"] = costs
        rows = []
        for head in ("yolov8", "hyctas"):
            rows += [row.to_json() for row in run_bench(
                self.specs, head, config.scale, config.imgsz, 1, self.device,
                repeats=config.bench_repeats, warmup=1, sizes=(len(self.specs),), progress=False)]
        self.results["speed"] = rows


def run_paper(config: ExperimentConfig) -> dict:
    """Runs every comparison, writes ``results.json`` and ``report.md``; returns the results."""
    from model.train.experiment_report import write_report

    results = PaperExperiment(config).run()
    write_results(Path(config.out), results, write_report(results))
    return results


def write_results(out: Path, results: dict, report: str) -> None:
    """An experiment's ``results.json`` and ``report.md``."""
    write_json_atomic(out / "results.json", results)
    (out / "report.md").write_text(report, encoding="utf-8")

