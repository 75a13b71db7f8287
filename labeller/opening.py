"""Opening a workspace for work: :class:`~labeller.workspace.Workspace` connects and
migrates; :func:`open_workspace` then does the upkeep an older workspace needs, so that
the commands that read or write labels see a store that matches this teelab:

1. the tasks and classes that the workspace's schema gained are added to the store;
2. per-image summaries that older rules computed are recomputed.

Both are no-ops on a workspace that is up to date (two small reads).
"""

from __future__ import annotations

from pathlib import Path

from labeller.summary import refresh_stale_summaries
from labeller.workspace import Workspace


def open_workspace(path: Path, db_url: str | None = None, *, create: bool = False) -> Workspace:
    """Opens the workspace at ``path`` (creating it first where ``create`` and there is
    none) and brings its store up to date. The caller closes it (it is a context manager)."""
    ws = Workspace.open_or_create(path, db_url) if create else Workspace.open(path, db_url)
    try:
        with ws.write() as session:
            ws.sync_catalog(session)
        refresh_stale_summaries(ws)
    except BaseException:
        ws.close()
        raise
    return ws
