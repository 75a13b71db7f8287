"""``teelab export-model CKPT --format onnx --out model.onnx``: a deployable model.

Writes the multi-task network (every task's head outputs before post-processing, batch
dynamic, batch norms folded) as ONNX, with its JSON beside it (``model.json``). Run it with
``teelab predict SRC --weights model.onnx --out OUT`` (onnxruntime, the same post-processing)
or with any ONNX runtime; see :mod:`model.onnx_export` for the inputs and outputs.
"""

import argparse
import json
from pathlib import Path

from common.errors import TeelabError

FORMATS = ("onnx",)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", type=Path, metavar="CKPT",
                   help="checkpoint: NAME.safetensors beside NAME.json")
    p.add_argument("--format", choices=FORMATS, default="onnx")
    p.add_argument("--out", type=Path, required=True, metavar="NAME.onnx",
                   help="file to write; its JSON goes beside it as NAME.json")
    p.add_argument("--force", action="store_true", help="overwrite an existing NAME.onnx")
    p.add_argument("--json", action="store_true")


def check_out(out: Path, force: bool) -> tuple[Path, Path]:
    """The (onnx, json) paths to write, refused before any work is done where they would
    overwrite something they should not."""
    from model.onnx_export import onnx_paths

    onnx_path, json_path = onnx_paths(out)
    if onnx_path.with_suffix(".safetensors").exists():
        raise TeelabError(f"{json_path} is the JSON of the checkpoint "
                          f"{onnx_path.with_suffix('.safetensors')}; choose another --out")
    for path in (onnx_path, json_path):
        if path.exists() and not path.is_file():
            raise TeelabError(f"{path}: exists and is not a file")
        if path.exists() and not force:
            raise TeelabError(f"{path} exists (use --force to overwrite it)")
    if not onnx_path.parent.is_dir():
        raise TeelabError(f"{onnx_path.parent}: no such folder")
    return onnx_path, json_path


def run(args: argparse.Namespace) -> int:
    from model.checkpoint import read_meta

    read_meta(args.checkpoint)  # a missing or malformed checkpoint: one line, at once
    check_out(args.out, args.force)
    try:
        import onnx  # noqa: F401  (torch's exporter needs it)
    except ImportError:
        raise TeelabError("export-model needs onnx (pip install 'teelab[onnx]')") from None
    from model.checkpoint import load_checkpoint
    from model.onnx_export import export_onnx

    model, meta = load_checkpoint(args.checkpoint)
    onnx_path, json_path = export_onnx(model, meta, args.out)
    summary = {"onnx": str(onnx_path), "json": str(json_path), "tasks": list(model.specs),
               "imgsz": meta.get("imgsz", 640), "bytes": onnx_path.stat().st_size}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {onnx_path} ({summary['bytes'] / 1e6:.1f} MB, tasks "
              f"{', '.join(summary['tasks'])}, {summary['imgsz']} px, batch dynamic) and {json_path}")
    return 0
