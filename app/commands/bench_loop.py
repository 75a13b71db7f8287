"""``teelab bench loop``: the loop measured (see :mod:`app.loop_bench`).

    teelab bench loop --data DIR --rounds R --per-round N --order ORDER[,ORDER...]
                      [--json] [--plot PNG] [--out FOLDER] [--held-out N] [--epochs E]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.argtypes import check_device, comma_list, positive_int
from common.errors import TeelabError

DEFAULT_OUT = Path("runs") / "bench-loop"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", type=Path, required=True, metavar="DIR",
                   help="a labelled dataset folder (its labels are the simulated annotator's truth)")
    p.add_argument("--rounds", type=positive_int, required=True, metavar="R")
    p.add_argument("--per-round", type=positive_int, required=True, metavar="N",
                   help="images reviewed per round")
    p.add_argument("--order", type=comma_list, required=True, metavar="ORDER",
                   help="queue order, or several comma-separated (each from the same start): "
                        "label, uncertain, diverse, mix, random, ...")
    p.add_argument("--held-out", type=positive_int, default=None, metavar="N",
                   help="images of DIR set aside for scoring, never served (default: a quarter)")
    p.add_argument("--start-model", type=Path, default=None, metavar="CKPT",
                   help="the model the loop starts from (default: the shipped one)")
    p.add_argument("--epochs", type=positive_int, default=10, help="epochs per retrain run")
    p.add_argument("--batch", type=positive_int, default=8)
    p.add_argument("--lr", type=float, default=None, help="retrain learning rate (default: the workspace retrain setting)")
    p.add_argument("--tasks", type=comma_list, default=None,
                   help="tasks to review and train (default: DIR's labelled tasks the model has)")
    p.add_argument("--threads", type=positive_int, default=None)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="FOLDER",
                   help=f"where the workspaces go (default {DEFAULT_OUT}; replaced per order)")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="mAP and actions per image against reviewed images, one line per order")
    p.add_argument("--json", action="store_true")


def _checked(args: argparse.Namespace):
    from app.loop_bench import LoopSettings
    from labeller.queue import MODES
    from model.checkpoint import checkpoint_paths
    from model.data.dataset_folder import check_dataset_folder
    from static import STATIC_DIR

    unknown = [o for o in args.order if o not in MODES]
    if unknown:
        raise TeelabError(f"unknown order {', '.join(unknown)}; orders: {', '.join(MODES)}")
    if not args.data.is_dir():
        raise TeelabError(f"{args.data}: no such dataset folder")
    check_dataset_folder(args.data)
    start = args.start_model or STATIC_DIR / "models" / "teelab-tshirt-n"
    if not checkpoint_paths(start)[0].is_file() or not checkpoint_paths(start)[1].is_file():
        raise TeelabError(f"{start}: no such checkpoint (NAME.safetensors + NAME.json)")
    if args.plot is not None and args.plot.suffix.lower() != ".png":
        raise TeelabError(f"--plot {args.plot}: give a .png file")
    check_device(args.device)
    return LoopSettings(data=args.data, rounds=args.rounds, per_round=args.per_round,
                        orders=list(dict.fromkeys(args.order)), out=args.out,
                        start_model=Path(start), held_out=args.held_out or 0,
                        epochs=args.epochs, batch=args.batch, lr=args.lr, threads=args.threads,
                        device=args.device, tasks=args.tasks)


def run(args: argparse.Namespace) -> int:
    from app.loop_bench import run_loop

    settings = _checked(args)
    if not settings.held_out:
        from app.loop_bench import _names

        settings.held_out = max(1, len(_names(settings.data)) // 4)
    log = (lambda text: print(text, file=sys.stderr, flush=True)) if args.json else print
    result = run_loop(settings, log=log)
    if args.plot is not None:
        draw_loop_plot(result, args.plot)
        result["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print_table(result)
    return 0


def table_lines(result: dict) -> list[str]:
    """The table ``bench loop`` prints (markdown, so the README can hold it as it is)."""
    tasks = result["tasks"]
    head = ["order", "round", "reviewed", *(f"{t} mAP50 / 50-95" for t in tasks),
            "actions/image (round's images)", "actions/image (held out)",
            "polygons drawn/image (held out)", "promoted",
            "gate val images", "candidate mAP50 " + " / ".join(tasks)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for order, rows in result["orders"].items():
        for row in rows:
            scores = [f"{row['tasks'][t]['map50']:.3f} / {row['tasks'][t]['map']:.3f}"
                      if t in row["tasks"] else "-" for t in tasks]
            per_image = row["actions_per_image"]
            cells = [order, str(row["round"]), str(row["reviewed"]), *scores,
                     "-" if per_image is None else f"{per_image:.2f}",
                     f"{row['heldout_actions_per_image']:.2f}",
                     f"{row['heldout_drawn_per_image']:.2f}",
                     "-" if row["round"] == 0 else ("yes" if row["promoted"] else "no"),
                     str(row.get("gate_val_images", "-")), _candidate(row, tasks)]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def _candidate(row: dict, tasks: list[str]) -> str:
    scores = (row.get("candidate") or {}).get("tasks") or {}
    return " / ".join(f"{scores[t]['map50']:.3f}" for t in tasks if t in scores) or "-"


def print_table(result: dict) -> None:
    print(f"{result['data']}: {result['pool']} images served from, {result['held_out']} held "
          f"out; {result['per_round']} a round, {result['epochs']} epochs a retrain")
    print("\n".join(table_lines(result)))


def draw_loop_plot(result: dict, out: Path) -> None:
    """One PNG: per task mask mAP50, then actions per image (held out, and the round's
    images) and polygons drawn per image (held out), each against reviewed images, one
    line per order."""
    from model.train.curves import draw_panels

    orders = result["orders"]
    panels = []
    for task in result["tasks"]:
        lines = {o: [(r["reviewed"], r["tasks"][task]["map50"]) for r in rows if task in r["tasks"]]
                 for o, rows in orders.items()}
        panels.append((f"{task} mask mAP50 (held out)", lines, None))
    held = {o: [(r["reviewed"], r["heldout_actions_per_image"]) for r in rows]
            for o, rows in orders.items()}
    panels.append(("actions per image (held out)", held, None))
    drawn = {o: [(r["reviewed"], r["heldout_drawn_per_image"]) for r in rows]
             for o, rows in orders.items()}
    panels.append(("polygons drawn per image (held out)", drawn, None))
    served = {o: [(r["reviewed"], r["actions_per_image"]) for r in rows
                  if r["actions_per_image"] is not None] for o, rows in orders.items()}
    panels.append(("actions per image (round's images)", served, None))
    out.parent.mkdir(parents=True, exist_ok=True)
    draw_panels(panels, out, x_unit="reviewed", size=(400, 320))
