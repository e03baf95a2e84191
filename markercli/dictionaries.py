"""OpenCV ArUco/AprilTag dictionaries by name, and custom dictionary files.

One place that knows the names, so `gen`, `calibrate` and `detect` accept the
same spellings and give the same error for a wrong one.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from markercli.errors import InputError

#: Every predefined OpenCV ArUco dictionary, by its canonical name.
OPENCV_NAMES: tuple[str, ...] = (
    "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000",
    "DICT_5X5_50", "DICT_5X5_100", "DICT_5X5_250", "DICT_5X5_1000",
    "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
    "DICT_7X7_50", "DICT_7X7_100", "DICT_7X7_250", "DICT_7X7_1000",
    "DICT_ARUCO_ORIGINAL", "DICT_ARUCO_MIP_36h12",
)

#: The AprilTag 3 families, by the AprilTag library's names (the canonical spelling here).
APRILTAG_FAMILIES: tuple[str, ...] = (
    "tag16h5", "tag25h9", "tag36h10", "tag36h11",
    "tagStandard41h12", "tagStandard52h13", "tagCircle21h7", "tagCircle49h12", "tagCustom48h12",
)

#: AprilTag families OpenCV also has (as DICT_APRILTAG_*, drawn rotated 180 degrees
#: from the official images: see docs/conventions.md).
OPENCV_APRILTAG: dict[str, str] = {
    "tag16h5": "DICT_APRILTAG_16h5", "tag25h9": "DICT_APRILTAG_25h9",
    "tag36h10": "DICT_APRILTAG_36h10", "tag36h11": "DICT_APRILTAG_36h11",
}

#: Every canonical name: OpenCV's ArUco dictionaries, then the AprilTag families.
DICTIONARY_NAMES: tuple[str, ...] = OPENCV_NAMES + APRILTAG_FAMILIES

_BY_UPPER = {name.upper(): name for name in OPENCV_NAMES}
# tag36h11, 36h11, DICT_APRILTAG_36h11, apriltag_36h11, Standard41h12 ... any case
_APRILTAG_BY_KEY = {f.lower().removeprefix("tag"): f for f in APRILTAG_FAMILIES}


def _apriltag_key(key: str) -> str:
    k = key.lower()
    for prefix in ("dict_", "apriltag_", "apriltag", "tag"):
        k = k.removeprefix(prefix)
    return k


def is_apriltag(name: str) -> bool:
    """True for an AprilTag family (in any accepted spelling)."""
    return _apriltag_key(name.strip()) in _APRILTAG_BY_KEY


def canonical_name(name: str) -> str:
    """The canonical spelling of a predefined dictionary or AprilTag family, or
    the path of a custom dictionary file. Case and a missing ``DICT_`` prefix
    are forgiven (``6x6_250`` -> ``DICT_6X6_250``); AprilTag families are
    accepted in AprilTag's form and OpenCV's (``tag36h11``, ``36h11``,
    ``DICT_APRILTAG_36h11`` -> ``tag36h11``). Raises InputError listing valid names."""
    stripped = name.strip()
    april = _APRILTAG_BY_KEY.get(_apriltag_key(stripped))
    if april is not None:
        return april
    key = stripped.upper()
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    if key in _BY_UPPER:
        return _BY_UPPER[key]
    if name.lower().endswith((".yml", ".yaml", ".xml", ".json")):
        return name
    raise InputError(
        f"unknown dictionary '{name}': expected one of {', '.join(OPENCV_NAMES)}, an AprilTag family "
        f"({', '.join(APRILTAG_FAMILIES)}; DICT_APRILTAG_36h11 is tag36h11), "
        "or the path of an OpenCV dictionary file (.yml)"
    )


def _load(name: str) -> cv2.aruco.Dictionary:
    if name in OPENCV_NAMES:
        return _predefined(name)
    if name in APRILTAG_FAMILIES:
        if name not in OPENCV_APRILTAG:
            raise InputError(f"{name} is an AprilTag 3 family that OpenCV does not have: it needs the AprilTag "
                             "backend (detector backend apriltag)")
        return _predefined(OPENCV_APRILTAG[name])
    path = Path(name)
    if not path.is_file():
        raise InputError(f"dictionary file not found: {path}")
    st = path.stat()
    # keyed by the resolved path and its modification: another file of the same name (another
    # folder, or edited) is read again
    return _load_file(str(path.resolve()), st.st_mtime_ns, st.st_size, name)


@lru_cache(maxsize=64)
def _predefined(name: str) -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@lru_cache(maxsize=64)
def _load_file(resolved: str, _mtime_ns: int, _size: int, shown: str) -> cv2.aruco.Dictionary:
    path = Path(shown)
    try:
        fs = cv2.FileStorage(resolved, cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError):  # empty, binary or not YAML/XML/JSON at all
        raise InputError(f"{path}: not an OpenCV dictionary file (an empty or unreadable file; needs nmarkers, "
                         "markersize, marker_0...)") from None
    if not fs.isOpened():
        raise InputError(f"{path}: not an OpenCV dictionary file (OpenCV cannot open it)")
    try:
        node = fs.root()
        n_markers = int(node.getNode("nmarkers").real())
        marker_size = int(node.getNode("markersize").real())
        if n_markers <= 0 or marker_size <= 0:
            raise InputError(f"{path}: not an OpenCV dictionary file (needs nmarkers, markersize, marker_0...)")
        max_corr = node.getNode("maxCorrectionBits")
        max_corr_bits = int(max_corr.real()) if not max_corr.empty() else 0
        bits_rows = []
        for i in range(n_markers):
            text = node.getNode(f"marker_{i}").string()
            if len(text) != marker_size * marker_size or set(text) - {"0", "1"}:
                raise InputError(f"{path}: marker_{i} must be {marker_size * marker_size} characters of 0/1")
            bits = np.array([int(c) for c in text], dtype=np.uint8).reshape(marker_size, marker_size)
            bits_rows.append(cv2.aruco.Dictionary_getByteListFromBits(bits))
    finally:
        fs.release()
    return cv2.aruco.Dictionary(np.concatenate(bits_rows, axis=0), marker_size, max_corr_bits)


def get_dictionary(name: str) -> cv2.aruco.Dictionary:
    """The OpenCV dictionary for a name accepted by :func:`canonical_name`
    (for tag16h5/25h9/36h10/36h11 OpenCV's DICT_APRILTAG_*, in OpenCV's
    orientation). InputError for the AprilTag 3 families OpenCV lacks."""
    return _load(canonical_name(name))


def dictionary_size(name: str) -> int:
    """Number of markers (valid ids are 0 .. size-1) in a dictionary."""
    canon = canonical_name(name)
    if canon in APRILTAG_FAMILIES:
        from markercli import apriltag_lib

        return apriltag_lib.family_info(canon).ncodes
    return int(get_dictionary(canon).bytesList.shape[0])


def has_opencv(name: str) -> bool:
    """True when OpenCV's ArUco detector can read this dictionary."""
    canon = canonical_name(name)
    return canon not in APRILTAG_FAMILIES or canon in OPENCV_APRILTAG


def size_modules(name: str) -> int:
    """Modules across the square that ``size_m`` measures: OpenCV's black
    square (bits + 2), AprilTag's tag_size (``width_at_border``; for
    Standard/Circle/Custom tags the inner edge of the black ring)."""
    canon = canonical_name(name)
    if canon in APRILTAG_FAMILIES:
        from markercli import apriltag_lib

        return apriltag_lib.family_info(canon).width_at_border
    return int(get_dictionary(canon).markerSize) + 2


def marker_modules(name: str, marker_id: int) -> tuple[np.ndarray, int]:
    """The printed modules of a marker, bool (n, n), True = black, row 0 =
    the printed top, and the number of modules between the printed extent's
    edge and the ``size_m`` square (0 for OpenCV markers and classic AprilTag
    tags, whose extent is the black square; 2 or so for tagStandard41h12).

    AprilTag families are drawn from the library's code tables exactly like
    the official images (AprilRobotics/apriltag-imgs): official orientation,
    OpenCV's DICT_APRILTAG_* turned 180 degrees. The white outer ring of a
    classic tag's image is the quiet zone and is not part of the extent."""
    canon = canonical_name(name)
    check_id(canon, marker_id)
    if canon in APRILTAG_FAMILIES:
        img = apriltag_image(canon, marker_id)
        from markercli import apriltag_lib

        info = apriltag_lib.family_info(canon)
        if not info.reversed_border:
            return img[1:-1, 1:-1] == 0, 0
        return img == 0, (info.total_width - info.width_at_border) // 2
    d = get_dictionary(canon)
    side = int(d.markerSize) + 2
    return cv2.aruco.generateImageMarker(d, int(marker_id), side, borderBits=1) < 128, 0


def apriltag_image(family: str, tag_id: int) -> np.ndarray:
    """The official image of AprilTag `tag_id`, rendered from the library's code
    table: (total_width, total_width) uint8, 0 black, 255 white, row 0 = top.

    Layout (AprilTag 3's ``apriltag_to_image``): all black, then a white
    ring of side ``width_at_border + 2`` (classic tags: the outermost ring) or
    ``width_at_border`` (reversed-border Standard/Circle/Custom tags), then a
    white module at (bit_y, bit_x) + offset for every set bit, the code's most
    significant bit first."""
    from markercli import apriltag_lib

    info = apriltag_lib.family_info(family)
    code = int(apriltag_lib.codes(family)[tag_id])
    bx, by = (a.astype(np.int64) for a in apriltag_lib.bit_positions(family))
    bx = np.where(bx >= 2**31, bx - 2**32, bx)  # uint32 in C, negative for bits outside the border
    by = np.where(by >= 2**31, by - 2**32, by)
    tw, wb = info.total_width, info.width_at_border
    img = np.zeros((tw, tw), np.uint8)
    ring = wb + (0 if info.reversed_border else 2)
    s = (tw - ring) // 2
    img[s, s:s + ring] = img[s + ring - 1, s:s + ring] = 255
    img[s:s + ring, s] = img[s:s + ring, s + ring - 1] = 255
    off = (tw - wb) // 2
    for i in range(info.nbits):
        if (code >> (info.nbits - 1 - i)) & 1:
            img[by[i] + off, bx[i] + off] = 255
    return img


def check_id(name: str, marker_id: int) -> None:
    """Raise InputError unless `marker_id` exists in dictionary `name`."""
    n = dictionary_size(name)
    if not 0 <= marker_id < n:
        raise InputError(f"marker id {marker_id} is not in {canonical_name(name)}: valid ids are 0 to {n - 1}")
