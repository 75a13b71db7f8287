"""``teelab bench``: the seed paper's Table III on this machine; ``teelab bench loop``: the
labelling loop measured (:mod:`app.commands.bench_loop`)."""

import argparse
import json

from app.argtypes import check_device, comma_list, image_size, positive_int
from app.commands.info import resolve_tasks
from common.errors import TeelabError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tasks", type=comma_list, default=["state", "layer", "parts"],
                   help="schema tasks, or NAME:TYPE:NCLASSES")
    p.add_argument("--head", choices=("hyctas", "yolov8", "both"), default="both")
    p.add_argument("--scale", choices=("n", "s", "m", "l", "x"), default="n")
    p.add_argument("--imgsz", type=image_size, default=640)
    p.add_argument("--batch", type=positive_int, default=1)
    p.add_argument("--device", default="cpu")
    p.add_argument("--repeats", type=positive_int, default=10, help="timed runs per model")
    p.add_argument("--warmup", type=positive_int, default=2, help="untimed runs per model first")
    p.add_argument("--threads", type=positive_int, default=None,
                   help="torch CPU threads (default: the cores other processes leave free)")
    p.add_argument("--part", choices=("all", "table", "fusion"), default="all",
                   help="table: single- vs multi-task (Table III); fusion: folded batch norm "
                        "against a 3x3 convolution's throughput; all: both")
    p.add_argument("--json", action="store_true")
    sub = p.add_subparsers(dest="bench_kind", metavar="loop")
    from app.commands import bench_loop

    bench_loop.add_arguments(sub.add_parser(
        "loop", help="the loop measured: simulated review, real retrain, held-out mAP",
        description="the loop measured: simulated review, real retrain, held-out mAP"))


def run(args: argparse.Namespace) -> int:
    if getattr(args, "bench_kind", None) == "loop":
        from app.commands import bench_loop

        return bench_loop.run(args)
    from model.eval.bench import machine_description, run_bench, run_fusion_bench

    specs = resolve_tasks(args.tasks)
    if len(specs) < 2:
        raise TeelabError("bench needs at least two tasks to compare")
    check_device(args.device)
    from model.threads import apply_thread_policy

    apply_thread_policy(args.threads)
    heads = ("yolov8", "hyctas") if args.head == "both" else (args.head,)
    rows = []
    for head in heads if args.part != "fusion" else ():
        rows += run_bench(specs, head, args.scale, args.imgsz, args.batch, args.device,
                          args.repeats, args.warmup, progress=not args.json)
    fusion = None
    if args.part != "table":
        fusion = run_fusion_bench(args.imgsz, args.batch, args.device, args.repeats, args.warmup)
    result = {"device": args.device, "machine": machine_description(args.device),
              "imgsz": args.imgsz, "batch": args.batch, "scale": args.scale,
              "repeats": args.repeats, "rows": [row.to_json() for row in rows]}
    if fusion is not None:
        result["fusion"] = fusion.to_json()
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{result['machine']}; scale {args.scale}, {args.imgsz}px, batch {args.batch}, "
          f"median of {args.repeats}")
    if fusion is not None:
        print_fusion(fusion)
    if not rows:
        return 0
    print(f"{'head':<8}{'tasks':<34}{'single FPS':>11}{'MTL FPS':>9}{'speed-up':>10}"
          f"{'predicted':>10}{'ratio':>7}")
    for row in rows:
        ratio = row.speedup / row.predicted_speedup
        print(f"{row.head:<8}{','.join(row.tasks):<34}{row.single_fps:>11.2f}"
              f"{row.mtl_fps:>9.2f}{row.speedup:>9.2f}x{row.predicted_speedup:>9.2f}x"
              f"{ratio:>7.2f}")
    return 0


def print_fusion(row) -> None:
    conv = row.conv_gflops_per_s
    print(f"one-task yolov8 n segment (7 classes), {row.gflops:.2f} GFLOPs; a 3x3 conv "
          f"256ch 40x40 runs at {conv:.1f} GFLOP/s")
    runs = [("unfolded (torch eager)", row.unfolded_ms), ("BN folded", row.folded_ms),
            ("folded + channels-last (Predictor)", row.inference_ms)]
    if row.onnx_ms is None:
        print("  onnxruntime: not installed (pip install 'teelab[onnx]')")
    else:
        runs.append(("onnxruntime (export-model)", row.onnx_ms))
    for name, ms in runs:
        achieved = row.gflops / ms * 1000
        print(f"  {name:<36}{ms:>8.1f} ms{achieved:>8.1f} GFLOP/s{achieved / conv:>7.0%} of the conv")
    print(f"  fastest runs: folded + channels-last {row.inference_fraction_of_minima:.0%} of the "
          "fastest conv")
