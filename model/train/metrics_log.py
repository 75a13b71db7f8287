"""A run's ``metrics.jsonl``: one JSON object per finished epoch, appended by the loop.

The one place that knows the file's name and how to read it while a run may still be
writing it (a torn last line is dropped, not an error).
"""

from __future__ import annotations

import json
from pathlib import Path

METRICS_FILE = "metrics.jsonl"


def metrics_path(run_dir: str | Path) -> Path:
    return Path(run_dir) / METRICS_FILE


def append_metrics(run_dir: str | Path, row: dict) -> Path:
    path = metrics_path(run_dir)
    with open(path, "a", encoding="utf-8") as handle:
        handle.write(json.dumps(row) + "\n")
    return path


def read_metrics(path: str | Path) -> list[dict]:
    """The rows of a ``metrics.jsonl`` (none where there is no file yet); a torn line (a
    killed run, or one being written) is dropped."""
    path = Path(path)
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict):
            rows.append(row)
    return rows
