"""Image files: checks that run before anything lands, and the content-hashed media folder.

The size check reads the PNG IHDR or the JPEG SOF marker itself, so that a 20000 x 20000
image is refused from its first bytes, before cv2 would allocate gigabytes for it.
"""

from __future__ import annotations

import hashlib
import os
import stat
import struct
import sys
import threading
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from common.files import write_bytes_atomic

MAX_PIXELS = 100_000_000
# A 100 MP photo is rarely over 60 MB even as PNG; anything larger is refused unread.
MAX_FILE_BYTES = 256 * 1024 * 1024
IMAGE_EXTENSIONS = {".jpg": "jpeg", ".jpeg": "jpeg", ".png": "png"}
# Image types people may drop in a folder, which the store does not take.
OTHER_IMAGE_EXTENSIONS = {".bmp", ".gif", ".tif", ".tiff", ".webp", ".heic"}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers that carry the image size (C4, C8 and CC are not frames).
SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
READ_FLAGS = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
_STDERR_LOCK = threading.Lock()


class BadImage(ValueError):
    """A file that is not an image the store takes; the message says why."""


def read_image_file(path: Path, limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes; raises :class:`BadImage`.

    The checks run on the opened descriptor, so a name swapped between check and read is
    still caught. ``O_NONBLOCK`` keeps a FIFO from hanging the open; devices (a link to
    ``/dev/zero``), FIFOs and folders are refused before a byte is read.
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise BadImage("not a regular file (a device, FIFO, socket or folder)")
        if info.st_size > limit:
            raise BadImage(f"{info.st_size / 2**20:.0f} MiB, over the "
                           f"{limit // 2**20} MiB limit for an image file")
        with os.fdopen(fd, "rb", closefd=False) as handle:
            data = handle.read(limit + 1)
    finally:
        os.close(fd)
    if len(data) > limit:  # grew while we read it
        raise BadImage(f"over the {limit // 2**20} MiB limit for an image file")
    return data


def probe(data: bytes, extension: str) -> tuple[str, int, int]:
    """``(format, width, height)`` from the header; raises :class:`BadImage`."""
    if not data:
        raise BadImage("empty file (0 bytes)")
    if data.startswith(PNG_SIGNATURE):
        fmt, width, height = "png", *_png_size(data)
    elif data.startswith(b"\xff\xd8"):
        fmt, width, height = "jpeg", *_jpeg_size(data)
    else:
        expected = IMAGE_EXTENSIONS.get(extension.lower(), "image")
        raise BadImage(f"not a {expected.upper()} file (unknown header)")
    if IMAGE_EXTENSIONS.get(extension.lower()) not in (None, fmt):
        raise BadImage(f"a {fmt.upper()} file named {extension}")
    if width <= 0 or height <= 0:
        raise BadImage(f"header gives an empty image ({width}x{height})")
    if width * height > MAX_PIXELS:
        raise BadImage(f"{width}x{height} is {width * height / 1e6:.0f} MP, over the "
                       f"{MAX_PIXELS // 1_000_000} MP limit")
    return fmt, width, height


def _png_size(data: bytes) -> tuple[int, int]:
    """Walks every chunk, checking lengths and CRCs, so a cut or damaged PNG is caught."""
    pos, size, seen_end = len(PNG_SIGNATURE), None, False
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        end = pos + 12 + length
        if end > len(data):
            raise BadImage(f"truncated PNG (chunk {kind!r} runs past the end of the file)")
        body = data[pos + 4:pos + 8 + length]
        if zlib.crc32(body) != struct.unpack(">I", data[end - 4:end])[0]:
            raise BadImage(f"damaged PNG (bad CRC in chunk {kind!r})")
        if size is None:
            if kind != b"IHDR" or length != 13:
                raise BadImage("damaged PNG (first chunk is not IHDR)")
            size = struct.unpack(">II", data[pos + 8:pos + 16])
        if kind == b"IEND":
            seen_end = True
            break
        pos = end
    if size is None:
        raise BadImage("truncated PNG (no IHDR)")
    if not seen_end:
        raise BadImage("truncated PNG (no IEND chunk)")
    return size


def _jpeg_size(data: bytes) -> tuple[int, int]:
    pos, size = 2, None
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            raise BadImage("damaged JPEG (marker expected)")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            pos += 2
            continue
        length = struct.unpack(">H", data[pos + 2:pos + 4])[0]
        if length < 2 or pos + 2 + length > len(data):
            raise BadImage("truncated JPEG (a header segment runs past the end of the file)")
        if marker in SOF_MARKERS:
            if length < 7:
                raise BadImage("damaged JPEG (short frame header)")
            height, width = struct.unpack(">HH", data[pos + 5:pos + 9])
            size = (width, height)
        if marker == 0xDA:  # start of scan: the header is over
            if size is None:
                raise BadImage("damaged JPEG (no frame header before the scan)")
            # Entropy-coded data stuffs every 0xFF with 0x00, so FFD9 here is the real end.
            if data.rfind(b"\xff\xd9") < pos:
                raise BadImage("truncated JPEG (no end-of-image marker)")
            return size
        pos += 2 + length
    raise BadImage("truncated JPEG (no image data)")


@contextmanager
def _decoder_quiet() -> Iterator[None]:
    """Sends file descriptor 2 to /dev/null while a decoder runs: libjpeg and libpng print
    their warnings on it themselves ("Corrupt JPEG data ..."), and a refusal is reported
    as one line, not as their chatter. The lock keeps two decodes from racing on fd 2."""
    with _STDERR_LOCK:
        sys.stderr.flush()
        saved = os.dup(2)
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 2)
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            os.close(null)


def check_decodes(data: bytes, width: int, height: int) -> None:
    """Decodes the whole image once; raises :class:`BadImage` if that fails."""
    with _decoder_quiet():
        _check_decodes(data, width, height)


def _check_decodes(data: bytes, width: int, height: int) -> None:
    pixels = cv2.imdecode(np.frombuffer(data, np.uint8), READ_FLAGS)
    if pixels is None:
        raise BadImage("cannot be decoded")
    if pixels.shape[:2] != (height, width):
        raise BadImage(f"decodes to {pixels.shape[1]}x{pixels.shape[0]}, header says "
                       f"{width}x{height}")
    if data.startswith(b"\xff\xd8") and _scan_runs_short(data, pixels):
        raise BadImage("truncated JPEG (its image data ends before the last block)")


# Bytes libjpeg would read as image data if a scan ended early. Seeded, without 0xFF (a
# marker prefix), so that the check is the same on every run.
_PROBE_FILL = bytes(np.random.default_rng(0).integers(0, 255, 256, dtype=np.uint8))


def _scan_runs_short(data: bytes, pixels: np.ndarray) -> bool:
    """True where the scan data stops before the last block.

    libjpeg meets the end marker early, warns on stderr only, and fills the rest with
    zeros, so cv2 (and PIL) return a whole, partly grey image. The test: put bytes
    before the end marker. A complete scan never reads them (libjpeg skips bytes
    between the scan and the marker); a short one decodes them into its next blocks,
    so the pixels change.
    """
    end = data.rfind(b"\xff\xd9")
    probed = cv2.imdecode(np.frombuffer(data[:end] + _PROBE_FILL + data[end:], np.uint8),
                          READ_FLAGS)
    return probed is None or probed.shape != pixels.shape or not np.array_equal(probed, pixels)


def read_bgr(path: Path) -> np.ndarray:
    """The stored pixels as BGR uint8 (H, W, 3); EXIF rotation is ignored, so that pixel
    coordinates match the width and height the store keeps."""
    pixels = cv2.imread(str(path), READ_FLAGS)
    if pixels is None:
        raise BadImage(f"{path}: cannot be decoded")
    return pixels


def content_hash(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def media_name(sha256: str, fmt: str) -> str:
    return f"{sha256}.{'jpg' if fmt == 'jpeg' else fmt}"


def write_media(folder: Path, name: str, data: bytes) -> bool:
    """Writes ``folder/name`` atomically; returns False where it was there already."""
    path = Path(folder) / name
    if path.exists():
        return False
    write_bytes_atomic(path, data)
    return True
