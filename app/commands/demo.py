"""``teelab demo``: a pre-annotated demo workspace, served."""

import argparse
import time

from app.argtypes import port
from app.commands.serve import add_token_arguments, resolve_token
from app.commands.workspace_args import add_workspace_arguments


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_workspace_arguments(p)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=port, default=8080)
    add_token_arguments(p)
    p.add_argument("--device", default="cpu", help="device for pre-annotation")
    p.add_argument("--no-serve", action="store_true", help="build the workspace, then stop")


def run(args: argparse.Namespace) -> int:
    from labeller.demo import build_demo

    started = time.monotonic()
    ws, report = build_demo(args.workspace, args.db, device=args.device)
    counts = ", ".join(f"{n} {task}" for task, n in sorted(report.proposals.items())) or "none new"
    print(f"teelab demo: {ws.path}: {report.photos_added} photos and {report.scenes_added} "
          f"synthetic scenes added; {report.images_annotated} images pre-annotated by "
          f"{report.version} (proposals: {counts}) in {time.monotonic() - started:.0f} s",
          flush=True)
    ws.close()
    if args.no_serve:
        return 0
    from app.ui.server import serve

    serve(workspace=args.workspace, db_url=args.db, host=args.host, port=args.port,
          token=resolve_token(args))
    return 0
