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

#: Every predefined OpenCV dictionary, by its canonical name.
DICTIONARY_NAMES: tuple[str, ...] = (
    "DICT_4X4_50", "DICT_4X4_100", "DICT_4X4_250", "DICT_4X4_1000",
    "DICT_5X5_50", "DICT_5X5_100", "DICT_5X5_250", "DICT_5X5_1000",
    "DICT_6X6_50", "DICT_6X6_100", "DICT_6X6_250", "DICT_6X6_1000",
    "DICT_7X7_50", "DICT_7X7_100", "DICT_7X7_250", "DICT_7X7_1000",
    "DICT_ARUCO_ORIGINAL", "DICT_ARUCO_MIP_36h12",
    "DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9", "DICT_APRILTAG_36h10", "DICT_APRILTAG_36h11",
)

_BY_UPPER = {name.upper(): name for name in DICTIONARY_NAMES}


def canonical_name(name: str) -> str:
    """The canonical spelling of a predefined dictionary name, or the path of a
    custom dictionary file. Case and a missing ``DICT_`` prefix are forgiven
    (``6x6_250`` -> ``DICT_6X6_250``). Raises InputError listing valid names."""
    key = name.strip().upper()
    if not key.startswith("DICT_"):
        key = "DICT_" + key
    if key in _BY_UPPER:
        return _BY_UPPER[key]
    if name.lower().endswith((".yml", ".yaml", ".xml", ".json")):
        return name
    raise InputError(
        f"unknown dictionary '{name}': expected one of {', '.join(DICTIONARY_NAMES)}, "
        "or the path of an OpenCV dictionary file (.yml)"
    )


def _load(name: str) -> cv2.aruco.Dictionary:
    if name in DICTIONARY_NAMES:
        return _predefined(name)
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
    """The OpenCV dictionary for a name accepted by :func:`canonical_name`."""
    return _load(canonical_name(name))


def dictionary_size(name: str) -> int:
    """Number of markers (valid ids are 0 .. size-1) in a dictionary."""
    return int(get_dictionary(name).bytesList.shape[0])


def check_id(name: str, marker_id: int) -> None:
    """Raise InputError unless `marker_id` exists in dictionary `name`."""
    n = dictionary_size(name)
    if not 0 <= marker_id < n:
        raise InputError(f"marker id {marker_id} is not in {canonical_name(name)}: valid ids are 0 to {n - 1}")
