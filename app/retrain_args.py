"""The arguments only ``teelab train --workspace`` reads (kept light: every ``teelab``
command builds its parser, so this must not import the store or torch)."""

import argparse

from app.argtypes import positive_int, unit_fraction


def add_workspace_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments only ``train --workspace`` reads."""
    p.add_argument("--nproc", type=positive_int, default=1,
                   help="with --workspace: train under torchrun with N processes")
    p.add_argument("--promote-threshold", type=unit_fraction, default=None,
                   help="with --workspace: the largest drop of a task's mask mAP50-95 that "
                        "still promotes, as a fraction (default: the workspace's retrain "
                        "setting, half a point unless set)")
    p.add_argument("--no-preannotate", action="store_true",
                   help="with --workspace: do not pre-annotate the queue after a promotion")
    p.add_argument("--run-id", type=positive_int, help=argparse.SUPPRESS)
