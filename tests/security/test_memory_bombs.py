"""Class 2 of issue 14: memory bombs in import. Each import runs as ``teelab`` in a
subprocess with 1.5 GB of address space and a time limit; the bombs are refused by name
before they are read, and the good images beside them land."""

import os
import struct
import zlib

from pycocotools import mask as mask_utils

from tests.security.hostile import (
    H,
    W,
    annotation,
    assert_one_line_error,
    good_images,
    imported,
    refused_reasons,
    run_capped,
    state_file,
)

BOMB_SIDE = 20000


def test_import_bombs(tmp_path):
    data = tmp_path / "data"
    images = good_images(data, ["good1.png", "good2.png", "rle.png"])
    rle_list = {"size": [BOMB_SIDE, BOMB_SIDE], "counts": [BOMB_SIDE * BOMB_SIDE]}
    # The same mask as pycocotools' compressed string (made without allocating it).
    rle_string = mask_utils.frPyObjects(rle_list, BOMB_SIDE, BOMB_SIDE)
    rle_string["counts"] = rle_string["counts"].decode()
    annotations = [annotation(1, 1), annotation(2, 3, rle_list), annotation(3, 3, rle_string),
                   annotation(4, 2)]
    state_file(data, images, annotations)
    folder = data / "images"
    os.symlink("/dev/zero", folder / "zero.jpg")
    with open(folder / "huge.jpg", "wb") as handle:  # sparse: 3 GiB on no disk
        handle.write(b"\xff\xd8\xff\xe0")
        handle.truncate(3 * 2**30)
    os.mkfifo(folder / "pipe.jpg")

    result = run_capped("import", "data", "--workspace", "ws", "--json", cwd=tmp_path,
                        timeout=90)
    assert_one_line_error(result, "rle.png", "zero.jpg", "huge.jpg", "pipe.jpg")
    report = imported(result)
    reasons = refused_reasons(report)
    assert f"{BOMB_SIDE}x{BOMB_SIDE}, the image is {W}x{H}" in reasons["rle.png"]
    assert "not a regular file" in reasons["zero.jpg"]
    assert "not a regular file" in reasons["pipe.jpg"]
    assert "over the 256 MiB limit" in reasons["huge.jpg"]
    assert report["added"] == 2 and report["annotations"] == {"state": 2}


def _zip_bomb(path, unpacked: int) -> None:
    """A torch-style zip whose ``archive/data.pkl`` inflates to ``unpacked`` zero bytes
    (sizes given honestly), written from one small deflate block repeated: full flushes
    make each copy stand alone."""
    chunk = 16 * 2**20
    compressor = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = compressor.compress(bytes(chunk)) + compressor.flush(zlib.Z_FULL_FLUSH)
    body = block * (unpacked // chunk) + b"\x03\x00"  # then an empty final block
    crc = 0
    zeros = bytes(chunk)
    for _ in range(unpacked // chunk):
        crc = zlib.crc32(zeros, crc)
    name = b"archive/data.pkl"
    local = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, 8, 0, 0, crc, len(body), unpacked,
                        len(name), 0) + name
    central = struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, 8, 0, 0, crc, len(body),
                          unpacked, len(name), 0, 0, 0, 0, 0, 0) + name
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, 1, 1, len(central),
                      len(local) + len(body), 0)
    path.write_bytes(local + body + central + end)


def test_pickle_zip_bomb(tmp_path):
    _zip_bomb(tmp_path / "bomb.pt", 2 * 2**30)
    assert (tmp_path / "bomb.pt").stat().st_size < 8 * 2**20
    result = run_capped("compose", "--from", "bomb.pt", "--backbone-from", "bomb.pt",
                        "--out", "x", cwd=tmp_path, timeout=90)
    assert_one_line_error(result)
    assert "bomb.pt" in result.stderr and "data.pkl unpacks to 2048 MiB" in result.stderr
