"""Atomic file writes and JSON files: a reader sees the old file, or the whole new one.

Every write goes to a temporary name beside its target (a dot name, which folder scans
skip), is synced to disk and renamed over the target. A rename within one folder is
atomic, so a crash or a concurrent reader never meets half a file.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from common.errors import TeelabError


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yields a temporary path beside ``path`` for the caller to write; when the block ends
    without error that file is synced and renamed onto ``path``. On error it is removed and
    ``path`` keeps what it held."""
    path = Path(path)
    # The pid keeps two processes writing the same target off each other's temporary file.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def copy_atomic(src: str | Path, dst: str | Path) -> Path:
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)
    return Path(dst)


def write_json_atomic(path: str | Path, data: Any) -> Path:
    # dumps, not dump: only the one-shot encoder runs in C (several times faster).
    return write_text_atomic(path, json.dumps(data, separators=(",", ":")))


def read_json(path: str | Path) -> Any:
    """The parsed file; a malformed or unreadable file is one clear :class:`TeelabError`."""
    try:
        with open(path, encoding="utf-8") as handle:
            return json.load(handle)
    except json.JSONDecodeError as exc:
        raise TeelabError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno})") from None
    except OSError as exc:
        raise TeelabError(f"{path}: cannot read ({exc.strerror})") from None
