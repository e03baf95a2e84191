"""The pixel size an image file's header claims, read the way OpenCV's decoders will read it, without
decoding anything: the first line of defence against decompression bombs (markercli.sources).

OpenCV's imdecode picks its decoder by the file's first bytes, not its name, and its decoders (libpng,
libjpeg, the Radiance and PxM readers ...) are more forgiving than Pillow's parsers: a PNG whose
ancillary chunk has a bad CRC is decoded by libpng but refused by Pillow, and Pillow reads no Radiance
.hdr at all. So the formats whose size sits at a fixed place, or after a short walk, are read here by
their signature (PNG, JPEG, BMP, WebP, GIF, Radiance HDR, PFM, PNM, Sun raster); TIFF, JPEG 2000 and
the rest are left to Pillow (markercli.sources.header_size). Only the file's first :data:`HEAD_BYTES`
are read, plus (JPEG) one short read per segment header.
"""

from __future__ import annotations

import re
import struct
from typing import BinaryIO

#: bytes read from the start of a file to find its size (a Radiance header or a PNM comment block
#: longer than this is not sized here)
HEAD_BYTES = 64 * 1024


def _png(head: bytes, f: BinaryIO) -> tuple[int, int] | None:
    # libpng reads IHDR, the first chunk, whatever the CRC of the chunks after it
    if len(head) >= 24 and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    return None


#: JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic); C4, C8 and CC are not frames
_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _jpeg(head: bytes, f: BinaryIO) -> tuple[int, int] | None:
    """The first start-of-frame's size, walking the segments (EXIF and ICC blocks come before it)."""
    pos = 2
    for _ in range(100_000):
        f.seek(pos)
        b = f.read(2)
        while len(b) == 2 and b[0] == 0xFF and b[1] == 0xFF:  # fill bytes
            pos += 1
            f.seek(pos)
            b = f.read(2)
        if len(b) < 2 or b[0] != 0xFF:
            return None
        marker = b[1]
        if marker in (0x01, *range(0xD0, 0xD8)):  # no length
            pos += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image or start of scan before any frame header
            return None
        seg = f.read(7)
        if len(seg) < 2:
            return None
        length = struct.unpack(">H", seg[:2])[0]
        if marker in _SOF:
            if len(seg) < 7:
                return None
            h, w = struct.unpack(">HH", seg[3:7])
            return (w, h) if h else None  # height 0: given later (DNL), not sized here
        pos += 2 + length
    return None


def _bmp(head: bytes, f: BinaryIO) -> tuple[int, int] | None:
    if len(head) < 26:
        return None
    dib = struct.unpack("<I", head[14:18])[0]
    if dib == 12:
        return struct.unpack("<HH", head[18:22])
    w, h = struct.unpack("<ii", head[18:26])
    return abs(w), abs(h)


def _webp(head: bytes, f: BinaryIO) -> tuple[int, int] | None:
    if head[8:12] != b"WEBP" or len(head) < 30:
        return None
    kind = head[12:16]
    if kind == b"VP8X":
        return int.from_bytes(head[24:27], "little") + 1, int.from_bytes(head[27:30], "little") + 1
    if kind == b"VP8L":
        bits = int.from_bytes(head[21:25], "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if kind == b"VP8 ":
        w, h = struct.unpack("<HH", head[26:30])
        return w & 0x3FFF, h & 0x3FFF
    return None


def _gif(head: bytes, f: BinaryIO) -> tuple[int, int] | None:
    return struct.unpack("<HH", head[6:10]) if len(head) >= 10 else None


def _sun(head: bytes, f: BinaryIO) -> tuple[int, int] | None:
    return struct.unpack(">II", head[4:12]) if len(head) >= 12 else None


def _hdr(head: bytes, f: BinaryIO) -> tuple[int, int] | None:
    """Radiance RGBE: text lines, a blank line, then the resolution string ``-Y H +X W``, the only
    orientation OpenCV's reader (Bruce Walter's rgbe.c) takes."""
    end = head.find(b"\n\n")
    if end < 0:
        return None
    m = re.match(rb"-Y\s+(\d+)\s+\+X\s+(\d+)", head[end + 2:end + 64])
    return (int(m.group(2)), int(m.group(1))) if m else None


def _tokens(head: bytes, start: int, count: int) -> list[int] | None:
    """The first `count` whitespace-separated integers of a PNM / PFM header after byte `start`
    (``#`` comments skipped)."""
    text = re.sub(rb"#[^\n\r]*", b" ", head[start:start + 4096])
    found = re.findall(rb"\S+", text)[:count]
    if len(found) < count or not all(t.isdigit() for t in found):
        return None
    return [int(t) for t in found]


def _pnm(head: bytes, f: BinaryIO) -> tuple[int, int] | None:
    found = _tokens(head, 2, 2)
    return (found[0], found[1]) if found else None


#: (signature, reader): OpenCV's decoders are chosen by these first bytes too
_READERS = (
    (b"\x89PNG\r\n\x1a\n", _png),
    (b"\xff\xd8", _jpeg),
    (b"BM", _bmp),
    (b"RIFF", _webp),
    (b"GIF87a", _gif),
    (b"GIF89a", _gif),
    (b"\x59\xa6\x6a\x95", _sun),
    (b"#?", _hdr),
    (b"PF", _pnm),
    (b"Pf", _pnm),
    *((b"P" + bytes([c]), _pnm) for c in b"123456"),
)


def read_size(f: BinaryIO) -> tuple[int, int] | None:
    """(width, height) in pixels that the image file open in `f` (binary, seekable) claims, read by its
    signature, or None if its format is not one read here or its header gives no size."""
    head = f.read(HEAD_BYTES)
    for magic, reader in _READERS:
        if head.startswith(magic):
            try:
                size = reader(head, f)
            except (struct.error, ValueError, OSError):
                return None
            return None if size is None else (int(size[0]), int(size[1]))
    return None
