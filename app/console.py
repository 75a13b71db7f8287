"""What commands print beside their result: data warnings as one ``teelab: warning:`` line."""

from __future__ import annotations

import contextlib
import sys
import warnings
from collections.abc import Iterator


@contextlib.contextmanager
def data_warnings_on_stderr() -> Iterator[None]:
    """Prints each :class:`DataWarning` (a skipped file, named) as it happens, once.

    Loader workers forked inside the block inherit the printer, so a corrupt image met
    by a worker is reported the same way.
    """
    # Here, not at the top: every command module imports this one, and --help must not
    # pay for the dataset reader (torch, OpenCV) to print its usage.
    from tqdm import tqdm

    from model.data.data_index import DataWarning

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, DataWarning):
            # tqdm.write lifts a progress bar out of the way, so the line stands alone.
            tqdm.write(f"teelab: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = shown

