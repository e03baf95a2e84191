"""The AprilTag 3 C library (AprilRobotics/apriltag 3.4.x), as shipped by the
``apriltag-python`` wheel, through ctypes.

Why this binding: ``apriltag-python`` packages upstream AprilTag 3.4.5 (the
other PyPI bindings, pupil-apriltags and dt-apriltags, carry 3.1.x). Its
Python class exposes only threads, maxhamming, decimate, blur and
refine_edges; ``decode_sharpening``, the quad-threshold parameters, the
number of quads a frame produced and the families' code tables are fields of
the C structs. The wheel ships the full ``libapriltag.so``, so we use that
library directly for those, with the struct layouts of upstream's
``apriltag.h`` (only the leading, stable fields are declared).

The library is loaded by the path of the file apriltag-python's extension links, without importing the
extension (so another libapriltag loaded first, e.g. pupil-apriltags' 3.1.0 under the same soname, cannot
stand in for it), and a fresh detector's defaults are read back through these layouts before anything
is written into one: a library with other layouts is refused with the real cause.

Everything here is the library's own code; we neither copy nor rebuild it.
"""

from __future__ import annotations

import ctypes
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from markercli.errors import InputError

#: The AprilTag 3 families, by the library's names.
FAMILIES: tuple[str, ...] = (
    "tag16h5", "tag25h9", "tag36h10", "tag36h11", "tagCircle21h7", "tagCircle49h12",
    "tagCustom48h12", "tagStandard41h12", "tagStandard52h13",
)


#: Fewest pixels a side an image must have, at the library's decimated resolution, to be searched:
#: the smallest family (tag16h5) is 8 modules across with its white ring, and its quads are found
#: at the decimated resolution, so a smaller image holds no tag the library can find
MIN_SIDE_PX = 8


class _Family(ctypes.Structure):
    _fields_ = [
        ("ncodes", ctypes.c_uint32),
        ("codes", ctypes.POINTER(ctypes.c_uint64)),
        ("width_at_border", ctypes.c_int),
        ("total_width", ctypes.c_int),
        ("reversed_border", ctypes.c_bool),
        ("nbits", ctypes.c_uint32),
        ("bit_x", ctypes.POINTER(ctypes.c_uint32)),
        ("bit_y", ctypes.POINTER(ctypes.c_uint32)),
        ("h", ctypes.c_uint32),
        ("name", ctypes.c_char_p),
    ]


class _QuadThresh(ctypes.Structure):
    _fields_ = [
        ("min_cluster_pixels", ctypes.c_int),
        ("max_nmaxima", ctypes.c_int),
        ("critical_rad", ctypes.c_float),
        ("cos_critical_rad", ctypes.c_float),
        ("max_line_fit_mse", ctypes.c_float),
        ("min_white_black_diff", ctypes.c_int),
        ("deglitch", ctypes.c_int),
    ]


class _Detector(ctypes.Structure):
    # refine_edges / debug are `bool` in some 3.x headers and `int` in others; each is
    # followed by padding to the next 8- or 4-byte field, so c_int reads and writes both
    _fields_ = [
        ("nthreads", ctypes.c_int),
        ("quad_decimate", ctypes.c_float),
        ("quad_sigma", ctypes.c_float),
        ("refine_edges", ctypes.c_int),
        ("decode_sharpening", ctypes.c_double),
        ("debug", ctypes.c_int),
        ("qtp", _QuadThresh),
        ("tp", ctypes.c_void_p),
        ("nedges", ctypes.c_uint32),
        ("nsegments", ctypes.c_uint32),
        ("nquads", ctypes.c_uint32),
    ]


class _Matd(ctypes.Structure):
    _fields_ = [("nrows", ctypes.c_uint), ("ncols", ctypes.c_uint), ("data", ctypes.c_double * 1)]


class _Detection(ctypes.Structure):
    _fields_ = [
        ("family", ctypes.POINTER(_Family)),
        ("id", ctypes.c_int),
        ("hamming", ctypes.c_int),
        ("decision_margin", ctypes.c_float),
        ("H", ctypes.POINTER(_Matd)),
        ("c", ctypes.c_double * 2),
        ("p", (ctypes.c_double * 2) * 4),
    ]


class _ZArray(ctypes.Structure):
    _fields_ = [("el_sz", ctypes.c_size_t), ("size", ctypes.c_int), ("alloc", ctypes.c_int),
                ("data", ctypes.c_void_p)]


class _ImageU8(ctypes.Structure):
    _fields_ = [("width", ctypes.c_int32), ("height", ctypes.c_int32), ("stride", ctypes.c_int32),
                ("buf", ctypes.POINTER(ctypes.c_uint8))]


#: the apriltag-python release whose library these struct layouts were written for (pyproject pins it)
PINNED_VERSION = "3.4.5"

#: a fresh ``apriltag_detector_create()``'s fields in AprilTag 3.4.5 (apriltag.c): read back through the
#: layouts above at load, so that a library with other layouts is refused, not written into
_FRESH_DETECTOR = {"nthreads": 1, "quad_decimate": 2.0, "quad_sigma": 0.0, "refine_edges": 1,
                   "decode_sharpening": 0.25, "debug": 0}
_FRESH_QTP = {"min_cluster_pixels": 5, "max_nmaxima": 10, "max_line_fit_mse": 10.0, "min_white_black_diff": 5,
              "deglitch": 0}


def _linked_library() -> Path:
    """The libapriltag file the apriltag-python extension links (its NEEDED entry, found beside it
    through its RUNPATH $ORIGIN), located without importing the extension: a process that loaded
    another libapriltag first (pupil-apriltags ships 3.1.0 under the same soname) would make that
    import fail on a missing symbol, or bind the extension to the other library."""
    import importlib.util
    import re

    spec = importlib.util.find_spec("apriltag")
    if spec is None or not spec.submodule_search_locations:
        raise InputError("the AprilTag backend needs the apriltag-python package: "
                         f"pip install apriltag-python=={PINNED_VERSION}")
    folder = Path(next(iter(spec.submodule_search_locations)))
    for ext in sorted(folder.glob("apriltag*.so")) + sorted(folder.glob("apriltag*.pyd")):
        m = re.search(rb"(libapriltag[\w.-]*\.(?:so[\d.]*|dylib|dll))\0", ext.read_bytes())
        if m and (folder / m.group(1).decode()).exists():
            return folder / m.group(1).decode()
    found = sorted(folder.glob("libapriltag*.so*")) + sorted(folder.glob("libapriltag*.dylib"))
    if not found:
        raise InputError(f"apriltag-python at {folder} has no libapriltag library")
    return found[0]


def _other_apriltag_libraries(ours: Path) -> list[str]:
    """Other libapriltag files already mapped into this process (Linux /proc/self/maps), e.g. pupil-apriltags'."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return []
    paths = {line.split(None, 5)[-1] for line in maps.splitlines() if "libapriltag" in line}
    return sorted(p for p in paths if Path(p).resolve() != ours.resolve())


def _layout_problem(td) -> str | None:
    """Why the detector struct `td` (an _Detector read through our layouts) is not a fresh 3.4.5 one."""
    got = {k: getattr(td, k) for k in _FRESH_DETECTOR} | {k: getattr(td.qtp, k) for k in _FRESH_QTP}
    want = _FRESH_DETECTOR | _FRESH_QTP
    wrong = [f"{k} {got[k]!r} (expected {v!r})" for k, v in want.items() if abs(float(got[k]) - float(v)) > 1e-6]
    if abs(td.qtp.cos_critical_rad - 0.98480775) > 1e-6:
        wrong.append(f"qtp.cos_critical_rad {td.qtp.cos_critical_rad!r} (expected cos 10 deg)")
    return ", ".join(wrong) or None


def _declare(lib: ctypes.CDLL) -> None:
    """Argument and result types of the functions used (AttributeError for one the library lacks)."""
    lib.apriltag_detector_create.restype = ctypes.POINTER(_Detector)
    lib.apriltag_detector_add_family_bits.argtypes = [ctypes.POINTER(_Detector), ctypes.POINTER(_Family), ctypes.c_int]
    lib.apriltag_detector_destroy.argtypes = [ctypes.POINTER(_Detector)]
    lib.apriltag_detector_detect.restype = ctypes.POINTER(_ZArray)
    lib.apriltag_detector_detect.argtypes = [ctypes.POINTER(_Detector), ctypes.POINTER(_ImageU8)]
    lib.apriltag_detections_destroy.argtypes = [ctypes.POINTER(_ZArray)]
    lib.apriltag_to_image.restype = ctypes.POINTER(_ImageU8)
    lib.apriltag_to_image.argtypes = [ctypes.POINTER(_Family), ctypes.c_int]
    lib.image_u8_destroy.argtypes = [ctypes.POINTER(_ImageU8)]
    for name in FAMILIES:
        getattr(lib, f"{name}_create").restype = ctypes.POINTER(_Family)
        getattr(lib, f"{name}_destroy").argtypes = [ctypes.POINTER(_Family)]


@lru_cache(maxsize=1)
def _lib() -> ctypes.CDLL:
    """The AprilTag library apriltag-python ships, loaded by its path, its layouts checked.

    InputError with the real cause: apriltag-python missing, its library unloadable or lacking a
    function, or a fresh detector that does not read back as AprilTag 3.4.5's (another libapriltag
    bound first: the other copies mapped in the process are named)."""
    path = _linked_library()
    others = _other_apriltag_libraries(path)
    also = f"; another libapriltag is loaded in this process first: {', '.join(others)} (pupil-apriltags or " \
        "dt-apriltags ship AprilTag 3.1)" if others else ""
    try:
        lib = ctypes.CDLL(str(path))
        _declare(lib)
    except (OSError, AttributeError) as exc:
        raise InputError(f"cannot use the AprilTag library {path}: {exc}{also}") from None
    td = lib.apriltag_detector_create()
    try:
        problem = _layout_problem(td.contents)
    finally:
        lib.apriltag_detector_destroy(td)
    if problem:
        raise InputError(f"the AprilTag library {path} is not the AprilTag {PINNED_VERSION} markercli was written "
                         f"for (a fresh detector reads back {problem}): pip install "
                         f"apriltag-python=={PINNED_VERSION}{also}")
    return lib


@dataclass(frozen=True)
class FamilyInfo:
    """A family's layout: ncodes ids; total_width modules across the official
    image; width_at_border modules across the detected square (AprilTag's
    tag_size); nbits data bits; h the minimum Hamming distance."""

    name: str
    ncodes: int
    total_width: int
    width_at_border: int
    reversed_border: bool
    nbits: int
    h: int


_FAMILY_LOCK = threading.Lock()


@lru_cache(maxsize=None)
def _family_ptr(name: str):
    if name not in FAMILIES:
        raise InputError(f"unknown AprilTag family '{name}': expected one of {', '.join(FAMILIES)}")
    with _FAMILY_LOCK:
        return getattr(_lib(), f"{name}_create")()


def family_info(name: str) -> FamilyInfo:
    f = _family_ptr(name).contents
    return FamilyInfo(name, int(f.ncodes), int(f.total_width), int(f.width_at_border), bool(f.reversed_border),
                      int(f.nbits), int(f.h))


@lru_cache(maxsize=None)
def codes(name: str) -> np.ndarray:
    """The family's code table, (ncodes,) uint64: bit nbits-1-k of a code is data bit k."""
    f = _family_ptr(name).contents
    return np.ctypeslib.as_array(f.codes, shape=(f.ncodes,)).copy()


@lru_cache(maxsize=None)
def bit_positions(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(bit_x, bit_y): module column and row of each data bit, (nbits,) each,
    in the official image's frame minus its outer ring: 0 = the first module
    inside the total_width image's border offset (see :func:`tag_image`)."""
    f = _family_ptr(name).contents
    return (np.ctypeslib.as_array(f.bit_x, shape=(f.nbits,)).copy(),
            np.ctypeslib.as_array(f.bit_y, shape=(f.nbits,)).copy())


def library_image(name: str, tag_id: int) -> np.ndarray:
    """The library's own rendering (``apriltag_to_image``) of tag `tag_id`:
    (total_width, total_width) uint8, 0 = black, 255 = white, row 0 = top."""
    lib = _lib()
    info = family_info(name)
    if not 0 <= tag_id < info.ncodes:
        raise InputError(f"marker id {tag_id} is not in {name}: valid ids are 0 to {info.ncodes - 1}")
    img = lib.apriltag_to_image(_family_ptr(name), int(tag_id))
    try:
        im = img.contents
        buf = np.ctypeslib.as_array(im.buf, shape=(im.height, im.stride))
        return buf[:, : im.width].copy()
    finally:
        lib.image_u8_destroy(img)


@dataclass
class RawDetection:
    """One tag as the library reports it: p (4, 2) pixels, the library's corner
    order (tag coordinates (-1, 1), (1, 1), (1, -1), (-1, -1), tag y down =
    toward the official image's bottom), c (2,) centre, H (3, 3) tag -> pixels."""

    id: int
    hamming: int
    decision_margin: float
    p: np.ndarray
    c: np.ndarray
    H: np.ndarray


class Detector:
    """An ``apriltag_detector_t`` for one family, with its parameters set.

    Not thread-safe (one image at a time per detector), like the library."""

    def __init__(self, family: str, *, nthreads: int = 1, quad_decimate: float = 2.0, quad_sigma: float = 0.0,
                 refine_edges: bool = True, decode_sharpening: float = 0.25, max_hamming: int = 1,
                 min_white_black_diff: int | None = None):
        lib = _lib()
        self.family = family
        self._lib = lib
        _family_ptr(family)  # a known name
        # the detector keeps its decode table in the family (fam->impl) and frees it with
        # itself: each detector gets a family of its own
        self._fam = getattr(lib, f"{family}_create")()
        self._td = lib.apriltag_detector_create()
        td = self._td.contents
        td.nthreads = int(nthreads)
        td.quad_decimate = float(quad_decimate)
        td.quad_sigma = float(quad_sigma)
        td.refine_edges = int(bool(refine_edges))
        td.decode_sharpening = float(decode_sharpening)
        if min_white_black_diff is not None:
            td.qtp.min_white_black_diff = int(min_white_black_diff)
        self.max_hamming = int(max_hamming)
        lib.apriltag_detector_add_family_bits(self._td, self._fam, self.max_hamming)
        self.nquads = 0

    def detect(self, gray: np.ndarray) -> list[RawDetection]:
        """Tags in `gray` ((H, W) uint8). An image less than :data:`MIN_SIDE_PX` pixels a side once
        decimated holds no tag the library can find, and is not handed to it: the library reads out of
        bounds on images 2 rows high (4 with quad_decimate 2) and crashes the process."""
        a = np.ascontiguousarray(gray, dtype=np.uint8)
        if min(a.shape[:2]) / max(1.0, float(self._td.contents.quad_decimate)) < MIN_SIDE_PX:
            self.nquads = 0
            return []
        im = _ImageU8(a.shape[1], a.shape[0], a.strides[0], a.ctypes.data_as(ctypes.POINTER(ctypes.c_uint8)))
        za = self._lib.apriltag_detector_detect(self._td, ctypes.byref(im))
        try:
            n = za.contents.size
            ptrs = ctypes.cast(za.contents.data, ctypes.POINTER(ctypes.POINTER(_Detection)))
            out = []
            for k in range(n):
                d = ptrs[k].contents
                H = np.ctypeslib.as_array(ctypes.cast(ctypes.addressof(d.H.contents.data),
                                                      ctypes.POINTER(ctypes.c_double)), shape=(3, 3)).copy()
                out.append(RawDetection(int(d.id), int(d.hamming), float(d.decision_margin),
                                        np.array(d.p, dtype=np.float64), np.array(d.c, dtype=np.float64), H))
        finally:
            self._lib.apriltag_detections_destroy(za)
        self.nquads = int(self._td.contents.nquads)
        return out

    def __del__(self):
        td = getattr(self, "_td", None)
        if td:
            self._lib.apriltag_detector_destroy(td)
            self._td = None
            getattr(self._lib, f"{self.family}_destroy")(self._fam)
