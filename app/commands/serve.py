"""``teelab serve``: the labelling UI."""

import argparse
import os
import sys
from pathlib import Path

from app.argtypes import port
from app.commands.workspace_args import add_workspace_arguments
from common.errors import TeelabError
from labeller.queue import MODES


def add_token_arguments(p: argparse.ArgumentParser) -> None:
    """The access token: ``$TEELAB_TOKEN`` or ``--token-file``; ``--token`` still works but
    shows the token to everyone on the machine (``ps``), so it warns."""
    p.add_argument("--token-file", type=Path, metavar="FILE",
                   help="read the access token from FILE (else $TEELAB_TOKEN)")
    p.add_argument("--token", default=None,
                   help="access token on the command line (visible in ps: prefer "
                        "TEELAB_TOKEN or --token-file)")


def resolve_token(args: argparse.Namespace) -> str | None:
    if args.token is not None:
        sys.stderr.write("teelab: warning: --token shows the token to every user of this "
                         "machine (ps); set TEELAB_TOKEN or use --token-file instead\n")
        return args.token
    if args.token_file is not None:
        try:
            return args.token_file.read_text(encoding="utf-8").strip() or None
        except (OSError, UnicodeDecodeError) as exc:
            raise TeelabError(f"{args.token_file}: cannot read the token ({exc})") from None
    return os.environ.get("TEELAB_TOKEN") or None


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_workspace_arguments(p)
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=port, default=8080)
    p.add_argument("--queue", choices=MODES, default="label", metavar="ORDER",
                   help=f"the queue order each annotator starts in: {', '.join(MODES)} "
                        "(default label; the queue panel switches it)")
    add_token_arguments(p)


def run(args: argparse.Namespace) -> int:
    from app.ui.server import serve

    serve(workspace=args.workspace, db_url=args.db, host=args.host, port=args.port,
          token=resolve_token(args), queue=args.queue)
    return 0
