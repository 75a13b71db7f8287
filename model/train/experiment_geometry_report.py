"""``report.md`` of ``teelab experiment geometry``: separate branches against shared geometry.

One table per scored folder (the val split first, then each ``--score`` folder): per arm,
the class-agnostic garment mask AP (counted on the group's first task, where the folder
says how hidden each garment is), each task's mask mAP50 with its per-class AP50, and the
recall of garments by hidden share. The last line names the arm with the higher score on
the first ``--score`` folder: the mean of its garment mask AP50 and the mask mAP50 of the
group's other tasks (for ``state,layer``: garment AP50 and layer mAP50, the two figures
issue 15 sets targets for).
"""

from __future__ import annotations

from model.train.experiment_report import duration, markdown_table

VAL = "val split"


def _mask(entry: dict | None) -> dict:
    entry = entry or {}
    return entry.get("segm") or entry.get("bbox") or {}


def _task_cell(report: dict, task: str) -> str:
    scores = _mask(report.get("tasks", {}).get(task))
    if not scores:
        return "-"
    classes = ", ".join(f"{name} {value['map50']:.3f}"
                        for name, value in scores.get("per_class", {}).items())
    return f"{scores['map50']:.3f}" + (f" ({classes})" if classes else "")


def _garments(report: dict, task: str) -> dict:
    return report.get("tasks", {}).get(task, {}).get("garments", {})


def folder_score(report: dict, group: list[str]) -> float | None:
    """The mean of garment mask AP50 and the mask mAP50 of the group's later tasks."""
    values = [_mask(report.get("tasks", {}).get(task)).get("map50") for task in group[1:]]
    garments = _garments(report, group[0]).get("segm", {}).get("map50")
    values = [v for v in [garments, *values] if v is not None]
    return sum(values) / len(values) if values else None


def _rows(results: dict, folder: str) -> list[tuple[str, dict]]:
    """(label, report) per arm on ``folder``; the shared arm again with each task's own NMS."""
    rows = []
    for arm, run in results["arms"].items():
        rows.append((arm, run["val"] if folder == VAL else run["scores"].get(folder, {})))
        if folder in run.get("scores_own_nms", {}):
            rows.append((f"{arm}, each task's own NMS", run["scores_own_nms"][folder]))
    return rows


def _folder_table(results: dict, folder: str, group: list[str]) -> list[str]:
    labels, reports = zip(*_rows(results, folder), strict=True)
    tasks = list(dict.fromkeys(task for report in reports for task in report.get("tasks", {})))
    header = ["arm", "garment mask AP50", "garment AP50-95", *[f"{t} mask mAP50" for t in tasks],
              "recall 0-25 / 25-50 / 50-75 / 75-100 % hidden"]
    rows = []
    for arm, report in zip(labels, reports, strict=True):
        garments = _garments(report, group[0])
        recall = garments.get("recall_by_occlusion", {})
        rows.append([arm, f"{garments['segm']['map50']:.3f}" if garments else "-",
                     f"{garments['segm']['map']:.3f}" if garments else "-",
                     *[_task_cell(report, task) for task in tasks],
                     " / ".join(f"{row['recall']:.3f}" for row in recall.values()) or "-"])
    return [f"### {folder}", "", *markdown_table(header, rows), ""]


def winner_line(results: dict) -> str:
    group = results["config"]["group"]
    folders = results["config"]["score"]
    if not folders:
        return "No `--score` folder was given, so no arm is named the winner."
    folder = folders[0]
    scores = {arm: folder_score(run["scores"].get(folder, {}), group)
              for arm, run in results["arms"].items()}
    if any(v is None for v in scores.values()):
        return f"`{folder}` gave no score to compare."
    cells = ", ".join(f"{arm} {value:.3f}" for arm, value in scores.items())
    best = max(scores, key=scores.get)
    if len(set(scores.values())) == 1:
        return f"On `{folder}` both arms score the same ({cells})."
    return (f"Higher on `{folder}` (mean of garment mask AP50 and {', '.join(group[1:])} mask "
            f"mAP50): **{best}** ({cells}).")


def write_report(results: dict) -> str:
    config, data = results["config"], results["data"]
    group = config["group"]
    tasks = list(data["tasks"])
    splits = ", ".join(f"{n} {s}" for s, n in sorted(data["images"].items()))
    arms = "; ".join(f"{arm}: {run['epochs']} epochs, {run['steps']} steps, "
                     f"{duration(run['seconds'])} wall, {run['cpu_seconds'] / 60:.1f} CPU-minutes"
                     for arm, run in results["arms"].items())
    load = "/".join(f"{v:.1f}" for v in results["load_before"])
    lines = [
        f"# Shared geometry ({', '.join(group)}) against separate branches", "",
        f"- Data: `{data['folder']}`: {splits} images; tasks {', '.join(tasks)}.",
        f"- Start: `{config['weights']}`" if config["weights"] else "- Start: from scratch",
        f"- Both arms: scale {config['scale']}, imgsz {config['imgsz']}, {config['epochs']} epochs, "
        f"batch {config['batch']}, lr {config['lr'] or 'default'}, augment {config['augment']}, "
        f"AdamW, seed {config['seed']}, {config['threads']} thread(s)"
        + (f", at most {config['max_steps']} steps" if config.get("max_steps") else "")
        + (", trained at the same time" if config["parallel"] else ", one after the other") + ".",
        f"- Runs: {arms}.",
        f"- Machine: {results['machine']}; load average {load} at the start.",
        f"- Started {results['started']}; took {duration(results['seconds'])} in all.",
        "- Scores: COCO mask mAP50 of each arm's best checkpoint; garments: class-agnostic mask "
        f"AP on `{group[0]}`; recall: garments a proposal at score >= 0.25 covers at mask IoU 0.5.",
        ""]
    for folder in [VAL, *config["score"]]:
        lines += _folder_table(results, folder, group)
    lines += [winner_line(results), ""]
    return "\n".join(lines)
