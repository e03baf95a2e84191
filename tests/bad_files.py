"""Small files whose image header claims far more pixels than they hold (decompression bombs), per format."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np


def bomb_png(width: int = 100_000, height: int = 100_000) -> bytes:
    """A valid 70-byte PNG whose header claims width x height pixels (10 gigapixels by default)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 16)) + \
        chunk(b"IEND", b"")


def bmp_header(w: int, h: int) -> bytes:
    return b"BM" + struct.pack("<IHHI", 70, 0, 0, 54) + \
        struct.pack("<IiiHHIIiiII", 40, w, h, 1, 24, 0, 16, 2835, 2835, 0, 0) + b"\0" * 16


def jpeg_header(w: int, h: int) -> bytes:
    _, buf = cv2.imencode(".jpg", np.zeros((8, 8, 3), np.uint8))
    b = bytearray(buf.tobytes())
    i = b.find(b"\xff\xc0")  # SOF0: length, precision, then height and width
    b[i + 5:i + 9] = struct.pack(">HH", h, w)
    return bytes(b)


def tiff_header(w: int, h: int) -> bytes:
    tags = [(256, 4, w), (257, 4, h), (258, 3, 8), (259, 3, 1), (262, 3, 1), (273, 4, 122), (277, 3, 1),
            (278, 4, h), (279, 4, 16)]
    ifd = struct.pack("<H", len(tags)) + b"".join(
        struct.pack("<HHII", t, ty, 1, v) if ty == 4 else struct.pack("<HHIHH", t, ty, 1, v, 0)
        for t, ty, v in tags) + struct.pack("<I", 0)
    return b"II*\0" + struct.pack("<I", 8) + ifd + b"\0" * 16


def webp_header(w: int, h: int) -> bytes:
    body = b"WEBP" + b"VP8X" + struct.pack("<I", 10) + b"\0" * 4 + (w - 1).to_bytes(3, "little") + \
        (h - 1).to_bytes(3, "little")
    return b"RIFF" + struct.pack("<I", len(body)) + body


def png_bad_ancillary_crc(width: int = 15_000, height: int = 15_000) -> bytes:
    """A PNG that libpng (OpenCV) decodes but Pillow refuses: its tEXt chunk's CRC is wrong. Its rows
    are all zero, so the file is a few kB however large the header says it is."""
    def chunk(kind: bytes, data: bytes, crc_ok: bool = True) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc if crc_ok else crc ^ 1)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\0" * (width + 1) * 8, 9)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"tEXt", b"k\0v", crc_ok=False) + \
        chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def radiance_hdr(width: int, height: int) -> bytes:
    """A Radiance RGBE (.hdr) header for width x height pixels (a format Pillow does not read), with a
    few flat pixels after it."""
    return b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n" + f"-Y {height} +X {width}\n".encode() + \
        b"\x80\x80\x80\x80" * min(width * height, 64)


def sparse_file(path, size: int, head: bytes = b"") -> None:
    """A file of `size` bytes that takes no disk space past `head` (a hole): a 4 GB input in a test."""
    with open(path, "wb") as f:
        f.write(head)
        f.truncate(size)
