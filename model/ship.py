"""``python -m model.ship SRC DST``: a float16 copy of a checkpoint, for shipping.

Loading turns float16 weights back into float32, so the copy predicts like the source
up to float16 rounding; its JSON keeps the source's metadata and names it as parent.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from model.checkpoint import load_checkpoint, read_meta, save_checkpoint

KEEP = ("imgsz", "parts_convention", "data", "metrics", "train", "epoch")


def ship(source: Path, target: Path) -> Path:
    model, _ = load_checkpoint(source)
    meta = read_meta(source)
    extra = {key: meta[key] for key in KEEP if key in meta}
    weights, _ = save_checkpoint(model, target, {**extra, "parent": str(source)}, half=True)
    return weights


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m model.ship", description=__doc__)
    parser.add_argument("source", type=Path)
    parser.add_argument("target", type=Path)
    args = parser.parse_args(argv)
    weights = ship(args.source, args.target)
    print(f"{weights} ({weights.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
