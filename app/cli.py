"""``teelab``: one parser, one module per sub-command (see :mod:`app.commands`)."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from app.commands import COMMANDS
from common.errors import TeelabError
from model.threads import prefer_passive_waiting


class _Parser(argparse.ArgumentParser):
    """argparse, but errors follow the teelab convention: one line, exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"teelab: error: {message}\n")
        sys.exit(2)


def command_module(name: str):
    # "import" is a keyword, so its module is import_.py.
    return importlib.import_module(f"app.commands.{name}_" if name == "import" else f"app.commands.{name}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="teelab",
        description="Label and review t-shirts on tables, with a multi-task model in the loop.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, summary in COMMANDS.items():
        command = sub.add_parser(name, help=summary, description=summary)
        command_module(name).add_arguments(command)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    prefer_passive_waiting()  # before any command imports torch (see model.threads)
    args = build_parser().parse_args(argv)
    try:
        return int(command_module(args.command).run(args) or 0)
    except TeelabError as exc:
        sys.stderr.write(f"teelab: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("teelab: interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
