"""``report.md`` of ``teelab experiment paper``: tables shaped like the seed paper's.

- Table I: each task alone against the multi-task model (mask mAP50 and mAP50-95);
- Table III: the single-task models one after another against the one multi-task model
  (frames per second);
- Table IV: the ``yolov8`` head against the ``hyctas`` head in the multi-task model;
- Table V: transfer: the single-task weights composed without further training ("lw"),
  and adding an auxiliary task.
"""

from __future__ import annotations


def _pair(scores: dict | None, task: str) -> tuple[str, str]:
    entry = (scores or {}).get(task)
    if entry is None:
        return "-", "-"
    return f"{entry['map50']:.3f}", f"{entry['map']:.3f}"


def _delta(after: dict | None, before: dict | None, task: str) -> str:
    if not after or not before or task not in after or task not in before:
        return "-"
    return f"{after[task]['map'] - before[task]['map']:+.3f}"


def markdown_table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _scores(results: dict, run: str) -> dict | None:
    return results["runs"].get(run, {}).get("scores")


def duration(seconds: float) -> str:
    minutes, secs = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min" if hours else f"{minutes} min {secs:02d} s"


def _header(results: dict) -> list[str]:
    config, data = results["config"], results["data"]
    splits = ", ".join(f"{n} {s}" for s, n in sorted(data["images"].items()))
    instances = ", ".join(f"{t} {v['instances']}" for t, v in data["tasks"].items())
    runs = ", ".join(f"{name} {duration(run['seconds'])}" for name, run in results["runs"].items())
    return [
        "# The seed paper's comparisons on this dataset", "",
        f"- Data: `{data['folder']}`: {splits} images; instances: {instances}.",
        f"- Machine: {results['machine']}.",
        f"- Started {results['started']}; took {duration(results['seconds'])} in all ({runs}).",
        f"- Every run: scale {config['scale']}, imgsz {config['imgsz']}, {config['epochs']} epochs "
        f"(fine-tunes a third of that), batch {config['batch']}, augment {config['augment']}, "
        f"AdamW, seed {config['seed']}"
        + (f", at most {config['max_steps']} steps" if config.get("max_steps") else "") + ".",
        "- Scores: COCO mask mAP50 and mAP50-95 on the val split (box mAP for a task without "
        "masks), of each run's checkpoint after its last epoch.", ""]


def _table_one(results: dict, tasks: list[str]) -> list[str]:
    multi = _scores(results, "mtl-hyctas")
    rows = []
    for task in tasks:
        single = _scores(results, f"single-{task}")
        rows.append([task, *_pair(single, task), *_pair(multi, task), _delta(multi, single, task)])
    costs = results.get("costs", {}).get("hyctas")
    lines = ["## Table I: each task alone against the multi-task model (hyctas head)", ""]
    lines += markdown_table(["task", "single mAP50", "single mAP50-95", "MTL mAP50", "MTL mAP50-95",
                     "MTL - single (mAP50-95)"], rows)
    if costs:
        lines += ["", f"Parameters: {costs['singles']['params']:,} for the single-task models "
                      f"together, {costs['mtl']['params']:,} for the multi-task one; GFLOPs "
                      f"{costs['singles']['gflops']:.2f} against {costs['mtl']['gflops']:.2f}."]
    return lines + [""]


def _table_three(results: dict) -> list[str]:
    rows = [[row["head"], ", ".join(row["tasks"]), f"{row['single_fps']:.2f}", f"{row['mtl_fps']:.2f}",
             f"{row['speedup']:.2f}x", f"{row['predicted_speedup']:.2f}x"]
            for row in results.get("speed", [])]
    lines = ["## Table III: single-task models one after another against the multi-task model", "",
             f"Batch 1 at {results['config']['imgsz']} px, random input, median of "
             f"{results['config']['bench_repeats']} runs; predicted from GFLOPs.", ""]
    return lines + markdown_table(["head", "tasks", "single-task FPS", "MTL FPS", "speed-up", "predicted"],
                          rows) + [""]


def _table_four(results: dict, tasks: list[str]) -> list[str]:
    plain, hyctas = _scores(results, "mtl-yolov8"), _scores(results, "mtl-hyctas")
    rows = [[task, *_pair(plain, task), *_pair(hyctas, task), _delta(hyctas, plain, task)]
            for task in tasks]
    costs = results.get("costs", {})
    if costs:
        rows.append(["parameters", f"{costs['yolov8']['mtl']['params']:,}", "",
                     f"{costs['hyctas']['mtl']['params']:,}", "", ""])
        rows.append(["GFLOPs", f"{costs['yolov8']['mtl']['gflops']:.2f}", "",
                     f"{costs['hyctas']['mtl']['gflops']:.2f}", "", ""])
    lines = ["## Table IV: the yolov8 head against the hyctas head (multi-task model)", ""]
    return lines + markdown_table(["task", "yolov8 mAP50", "yolov8 mAP50-95", "hyctas mAP50",
                           "hyctas mAP50-95", "hyctas - yolov8 (mAP50-95)"], rows) + [""]


def _table_five(results: dict, tasks: list[str]) -> list[str]:
    lw = _scores(results, "lw")
    backbone = results["runs"].get("lw", {}).get("backbone_from", "?")
    rows = [[task, *_pair(_scores(results, f"single-{task}"), task), *_pair(lw, task),
             _delta(lw, _scores(results, f"single-{task}"), task)] for task in tasks]
    lines = ["## Table V: transfer between models", "",
             f"(a) \"lw\": the single-task models composed into one, backbone from {backbone}, "
             "each task's own neck and head, no further training.", ""]
    lines += markdown_table(["task", "single mAP50", "single mAP50-95", "lw mAP50", "lw mAP50-95",
                     "lw - single (mAP50-95)"], rows)
    main, tuned, aux = (_scores(results, name) for name in ("main", "main-ft", "main-ft-aux"))
    added = next((t for t in results["runs"].get("main-ft-aux", {}).get("tasks", [])
                  if t not in results["runs"].get("main", {}).get("tasks", [])), "?")
    ft_epochs = results["runs"].get("main-ft", {}).get("epochs", "?")
    rows = [[task, *_pair(main, task), *_pair(tuned, task), *_pair(aux, task),
             _delta(aux, tuned, task)] for task in results["runs"].get("main", {}).get("tasks", [])]
    lines += ["", f"(b) Adding the auxiliary task `{added}`: the model of the other tasks, then "
                  f"{ft_epochs} more epochs from it without and with a `{added}` branch added.", ""]
    lines += markdown_table(["task", "base mAP50", "base mAP50-95", "+ft mAP50", "+ft mAP50-95",
                     f"+ft with {added} mAP50", f"+ft with {added} mAP50-95",
                     "with - without (mAP50-95)"], rows)
    return lines + [""]


def write_report(results: dict) -> str:
    """The Markdown text of ``report.md``."""
    tasks = list(results["data"]["tasks"])
    lines = _header(results)
    lines += _table_one(results, tasks)
    lines += _table_three(results)
    lines += _table_four(results, tasks)
    lines += _table_five(results, tasks)
    return "\n".join(lines)
