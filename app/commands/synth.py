"""``teelab synth``: synthetic t-shirt scenes with exact labels (DESIGN section 6)."""

import argparse
import json
import sys
from pathlib import Path

from app.argtypes import (
    comma_list,
    count_range,
    image_size,
    non_negative_int,
    positive_int,
    unit_fraction,
)
from common.errors import TeelabError

SCENES = ("single", "gaps", "touching", "same-color", "pile", "side-view")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", type=Path, metavar="OUT", help="dataset folder to write")
    p.add_argument("--n", type=positive_int, default=None,
                   help="number of scenes (required unless --preset says it)")
    p.add_argument("--preset", choices=("pile-bench",), default=None,
                   help="pile-bench: the real-texture pile benchmark (fixed seed and size; "
                        "piles of the demo photos' garments, never trained on)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="random seed (default 0)")
    p.add_argument("--imgsz", type=image_size, default=640, help="image side in pixels")
    p.add_argument("--scenes", type=comma_list, default=None,
                   help=f"comma-separated scene kinds out of {','.join(SCENES)} "
                        "(default: all; with --paste-from: pile)")
    p.add_argument("--parts-convention", choices=("visual", "actual"), default="visual",
                   help="which half counts as top-half (DESIGN section 2)")
    p.add_argument("--paste-from", type=Path, metavar="WORKSPACE_OR_DATASET",
                   help="build piles from real labelled garments cut out of this dataset folder")
    p.add_argument("--recipe", type=Path, metavar="RECIPE",
                   help="write a mix of scene kinds described by a JSON recipe (docs/readme-train.md)")
    p.add_argument("--textures-from", type=Path, metavar="DATASET",
                   help="draw many synthetic shirts in real cloth cut from this dataset folder's garments")
    p.add_argument("--pile-garments", type=count_range, default=None, metavar="LOW-HIGH",
                   help="garments per pile scene (default 2-6)")
    p.add_argument("--pile-keep", type=unit_fraction, default=None, metavar="F",
                   help="each garment in a pile keeps at least this share visible (default 0.15)")
    p.add_argument("--camera", action="store_true",
                   help="add a real camera's white balance, blur, sensor noise and JPEG compression")
    p.add_argument("--preview", type=Path, metavar="PNG", help="also write a contact sheet")
    p.add_argument("--force", action="store_true", help="write into a non-empty OUT")
    p.add_argument("--json", action="store_true", help="print counts as JSON")


def run(args: argparse.Namespace) -> int:
    from labeller.synthetic.paste import PastePool
    from labeller.synthetic.scene import DEFAULT_PILE, PileStyle
    from labeller.synthetic.writer import check_scenes, generate_dataset, prepare_out

    if args.preset is not None:
        return _preset(args)
    if args.recipe is not None:
        return _recipe(args)
    if args.n is None:
        raise TeelabError("--n N is required (or --preset pile-bench)")
    scenes = check_scenes(args.scenes)
    prepare_out(args.out, args.force)
    pile = PileStyle(counts=args.pile_garments or DEFAULT_PILE.counts,
                     keep=DEFAULT_PILE.keep if args.pile_keep is None else args.pile_keep,
                     camera=args.camera)
    pool = None
    if args.textures_from is not None:
        from labeller.synthetic.scene import ShirtMaker
        from labeller.synthetic.textures import TexturePool

        if args.paste_from is not None:
            raise TeelabError("--textures-from dresses synthetic shirts; --paste-from uses real ones: pick one")
        pool = ShirtMaker(TexturePool.from_path(args.textures_from))
    if args.paste_from is not None:
        if args.paste_from.resolve() == args.out.resolve():
            raise TeelabError(f"{args.out}: cannot paste from the folder being written")
        pool = PastePool.from_path(args.paste_from, args.parts_convention)
        scenes = check_scenes(args.scenes or ["pile"])
    report = generate_dataset(args.out, args.n, seed=args.seed, imgsz=args.imgsz, scenes=scenes,
                              parts_convention=args.parts_convention, maker=pool, force=args.force,
                              progress=True, source="paste" if args.paste_from else "synthetic", pile=pile)
    if isinstance(pool, PastePool):
        report.refused.extend(pool.refused)
        report.skipped.extend(pool.skipped)
    return _finish(args, report)


def _refuse_scene_options(args: argparse.Namespace, why: str) -> None:
    """A preset or a recipe decides the scenes: any option that would too is an error."""
    given = [flag for flag, value in (("--n", args.n), ("--scenes", args.scenes), ("--paste-from", args.paste_from),
                                      ("--textures-from", args.textures_from),
                                      ("--pile-garments", args.pile_garments), ("--pile-keep", args.pile_keep),
                                      ("--camera", args.camera or None)) if value is not None]
    if given:
        raise TeelabError(f"{why}; drop {', '.join(given)}")


def _preset(args: argparse.Namespace) -> int:
    from labeller.synthetic.benchmark import write_pile_benchmark
    from labeller.synthetic.writer import prepare_out

    _refuse_scene_options(args, f"--preset {args.preset} fixes the data")
    prepare_out(args.out, args.force)
    return _finish(args, write_pile_benchmark(args.out, force=args.force, progress=True))


def _recipe(args: argparse.Namespace) -> int:
    from labeller.synthetic.recipe import load_recipe, write_mix

    _refuse_scene_options(args, "--recipe says what to draw")
    imgsz = args.imgsz if args.imgsz != 640 else None
    recipe = load_recipe(args.recipe, imgsz=imgsz)
    return _finish(args, write_mix(args.out, recipe, args.seed, force=args.force, progress=True))


def _finish(args: argparse.Namespace, report) -> int:
    from labeller.synthetic.preview import contact_sheet

    result = report.to_json()
    if args.preview is not None:
        result["preview"] = str(args.preview)
        result["preview_images"] = contact_sheet(args.out, args.preview)
    if args.json:
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
    else:
        counts = result["annotations"]
        print(f"wrote {result['written']} images to {args.out} ({counts['state']} state, "
              f"{counts['layer']} layer, {counts['parts']} parts, {counts.get('grasp', 0)} grasp annotations); "
              f"{result['skipped']} skipped, {result['refused']} refused")
    return 0
