"""``teelab``: one parser, one module per sub-command (see :mod:`app.commands`)."""

from __future__ import annotations

import argparse
import gc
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
    # "import" is a keyword, so its module is import_.py; "export-model" is export_model.py.
    module = name.replace("-", "_") + ("_" if name == "import" else "")
    return importlib.import_module(f"app.commands.{module}")


def named_command(argv: Sequence[str]) -> str | None:
    """The sub-command ``argv`` names, if any: the top-level parser has no options of its
    own besides ``--help``, so it is the first word."""
    return argv[0] if argv and argv[0] in COMMANDS else None


def build_parser(only: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The whole CLI. ``only``: the commands whose arguments are added (default: all). The
    others keep their name and summary, which is all that ``teelab --help`` prints, and
    their modules are not imported."""
    parser = _Parser(
        prog="teelab",
        description="Label and review t-shirts on tables, with a multi-task model in the loop.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, summary in COMMANDS.items():
        command = sub.add_parser(name, help=summary, description=summary)
        if only is None or name in only:
            command_module(name).add_arguments(command)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    prefer_passive_waiting()  # before any command imports torch (see model.threads)
    argv = sys.argv[1:] if argv is None else list(argv)
    # Only the named command's module is imported (and its arguments built): start-up cost.
    named = named_command(argv)
    args = build_parser(only=[named] if named else []).parse_args(argv)
    try:
        return int(command_module(args.command).run(args) or 0)
    except TeelabError as exc:
        sys.stderr.write(f"teelab: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("teelab: interrupted\n")
        return 130


def console_main() -> None:
    """The ``teelab`` executable: :func:`main`, then exit.

    The interpreter's shutdown runs full garbage collections over every object still
    alive; after SQLAlchemy's import that cost 0.15-0.25 CPU-s, as much as the rest of
    ``teelab models list`` did beside the imports. Freezing moves them out of the
    collector's reach (they are freed by reference counting as before), so the process
    ends at once. Only here, where the process ends next: a caller of :func:`main` that
    goes on (the test suite) keeps its collector as it was."""
    code = main()
    gc.freeze()
    sys.exit(code)


if __name__ == "__main__":
    console_main()
