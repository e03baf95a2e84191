"""AprilTag families: official images, orientation, both backends, real photos.

The references: the AprilTag 3 library itself (its apriltag_to_image rendering,
its detector through apriltag-python's own Python class, its estimate_tag_pose),
OpenCV's DICT_APRILTAG_* dictionaries, and real photos of printed tag36h11 tags
(tests/data/detect/apriltag, from the Duckietown AprilTag tests)."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from markercli import apriltag_lib, backends, dictionaries
from markercli.config import Camera, MarkersConfig, load_camera, load_markers, parse_model
from markercli.detect import MarkerDetector
from markercli.errors import ConfigError, InputError

DATA = Path(__file__).resolve().parents[1] / "data" / "detect" / "apriltag"
FAMILIES = dictionaries.APRILTAG_FAMILIES
PX = 16  # pixels per module of the rendered scenes


def _sample_ids(family: str) -> list[int]:
    n = apriltag_lib.family_info(family).ncodes
    return list(range(n)) if n <= 600 else list(range(0, n, max(1, n // 300)))


@pytest.mark.parametrize("family", FAMILIES)
def test_images_from_the_code_tables_equal_the_library_rendering(family):
    for i in _sample_ids(family):
        assert np.array_equal(dictionaries.apriltag_image(family, i), apriltag_lib.library_image(family, i)), i


@pytest.mark.parametrize("family", list(dictionaries.OPENCV_APRILTAG))
def test_opencv_draws_the_official_images_turned_180_degrees(family):
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionaries.OPENCV_APRILTAG[family]))
    side = d.markerSize + 2
    for i in range(d.bytesList.shape[0]):
        cv = cv2.aruco.generateImageMarker(d, i, side, borderBits=1)
        official = dictionaries.apriltag_image(family, i)[1:-1, 1:-1]
        assert np.array_equal(np.rot90(cv, 2), official), i
        assert not np.array_equal(cv, official), i


def _scene(family: str, tag_id: int, turn_deg: float = 0.0):
    """The official image of a tag (white margin), warped into a 640x480 view with a
    little perspective and turned by `turn_deg` in the image. Returns (image, (4, 2)
    corners of the size square in our order: the official image's TL, TR, BR, BL)."""
    official = dictionaries.apriltag_image(family, tag_id)
    info = apriltag_lib.family_info(family)
    big = cv2.resize(official, None, fx=PX, fy=PX, interpolation=cv2.INTER_NEAREST)
    m = 2 * PX
    canvas = np.full((big.shape[0] + 2 * m, big.shape[1] + 2 * m), 255, np.uint8)
    canvas[m:-m, m:-m] = big
    off = (info.total_width - info.width_at_border) // 2 * PX + m
    s = info.width_at_border * PX
    sq = np.array([[off, off], [off + s, off], [off + s, off + s], [off, off + s]], float) - 0.5
    w = canvas.shape[0]
    src = np.array([[0, 0], [w, 0], [w, w], [0, w]], np.float32) - 0.5
    a = math.radians(turn_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    dst = (np.array([[-110, -100], [105, -95], [100, 110], [-100, 100]], float) @ rot.T + [320, 240]).astype(np.float32)
    H = cv2.getPerspectiveTransform(src, dst)
    img = cv2.warpPerspective(canvas, H, (640, 480), flags=cv2.INTER_LINEAR, borderValue=255)
    img = cv2.GaussianBlur(img, (0, 0), 0.7)
    corners = cv2.perspectiveTransform(sq.reshape(-1, 1, 2), H).reshape(4, 2)
    return img, corners


@pytest.mark.parametrize("family", FAMILIES)
def test_an_official_print_of_every_family_reads_with_its_id_and_orientation(family):
    n = apriltag_lib.family_info(family).ncodes
    for tag_id, turn in ((0, 0.0), (n - 1, 90.0), (n // 2, -150.0)):
        img, truth = _scene(family, tag_id, turn)
        backs = ["apriltag"] + (["opencv"] if dictionaries.has_opencv(family) else [])
        for backend in backs:
            (d,) = MarkerDetector(MarkersConfig(dictionary=family), backend=backend).detect(img)
            assert d.id == tag_id and d.backend == backend and d.refined
            # corner 0 is the official image's top-left, whichever way the print is turned
            assert np.abs(d.corners_px - truth).max() < 1.0, (backend, d.corners_px, truth)


def test_yaw_to_align_of_an_official_print_is_right():
    """Down-looking camera, image top toward the nose: a print lying with its top
    toward the nose has its +X to the right of the body: turn +90 (clockwise)."""
    img, _ = _scene("tag36h11", 0)
    cam = Camera(np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]]), np.zeros(5), 640, 480)
    for backend in ("apriltag", "opencv"):
        (d,) = MarkerDetector(MarkersConfig(dictionary="DICT_APRILTAG_36h11", size_m=0.2), cam,
                              backend=backend).detect(img, (0.0, 0.0))
        assert d.yaw_to_align_deg == pytest.approx(90.0, abs=3.0), backend


@pytest.mark.parametrize("spelling", ["tag36h11", "TAG36H11", "36h11", "DICT_APRILTAG_36h11", "apriltag_36h11"])
def test_family_names_in_aprilTag_and_opencv_forms(spelling):
    assert dictionaries.canonical_name(spelling) == "tag36h11"


def test_new_families_by_name_and_a_clear_error_otherwise():
    assert dictionaries.canonical_name("tagstandard41h12") == "tagStandard41h12"
    assert dictionaries.canonical_name("Circle21h7") == "tagCircle21h7"
    with pytest.raises(InputError, match="tagStandard41h12"):
        dictionaries.canonical_name("tag99h1")
    with pytest.raises(InputError, match="needs the AprilTag backend"):
        dictionaries.get_dictionary("tagStandard41h12")
    with pytest.raises(InputError, match="OpenCV has no tagCircle21h7"):
        MarkerDetector(MarkersConfig(dictionary="tagCircle21h7"), backend="opencv")
    with pytest.raises(InputError, match="AprilTag families only"):
        MarkerDetector(MarkersConfig(dictionary="DICT_6X6_250"), backend="apriltag")


def test_auto_backend_follows_the_family_and_markers_yaml_overrides_it():
    assert MarkerDetector(MarkersConfig(dictionary="tag36h11")).backend_name == "apriltag"
    assert MarkerDetector(MarkersConfig(dictionary="DICT_4X4_50")).backend_name == "opencv"
    mk = parse_model(MarkersConfig, {"dictionary": "tag36h11", "detector": {"backend": "opencv", "preset": "small",
                                                                            "opencv": {"corner_refinement": "contour"}}},
                     "markers.yaml")
    det = MarkerDetector(mk)
    assert det.backend_name == "opencv" and det.params.cornerRefinementMethod == cv2.aruco.CORNER_REFINE_CONTOUR
    assert det.params.minMarkerPerimeterRate == pytest.approx(backends.OPENCV_PRESETS["small"]["min_marker_perimeter_rate"])
    mk = parse_model(MarkersConfig, {"dictionary": "tag36h11", "detector": {"apriltag": {"quad_decimate": 2.0}}}, "m")
    assert MarkerDetector(mk).backend.params["quad_decimate"] == 2.0
    with pytest.raises(ConfigError, match="detector.apriltag.quad_decimate"):
        parse_model(MarkersConfig, {"detector": {"apriltag": {"quad_decimate": 0.5}}}, "markers.yaml")
    with pytest.raises(ConfigError, match="detector.preset"):
        parse_model(MarkersConfig, {"detector": {"preset": "tiny"}}, "markers.yaml")


# ---------------------------------------------------------------------------
# Real photos
# ---------------------------------------------------------------------------


def _library(decimate: float = 1.0, maxhamming: int = 2):
    import apriltag

    return apriltag.apriltag("tag36h11", decimate=decimate, maxhamming=maxhamming)


@pytest.mark.parametrize("name", ["test_image_multiple_01.png", "test_image_multiple_05.png"])
def test_real_photos_apriltag_backend_matches_the_library(name):
    img = cv2.imread(str(DATA / name), cv2.IMREAD_GRAYSCALE)
    ref = {d["id"]: np.asarray(d["lb-rb-rt-lt"])[::-1] - 0.5 for d in _library().detect(img)}
    default = {d["id"] for d in _library(decimate=2.0).detect(img)}
    assert len(ref) >= 4
    dets = MarkerDetector(load_markers(DATA / "markers.yaml"), load_camera(DATA / "camera_multiple.yaml")).detect(img)
    ours = {d.id: d for d in dets}
    assert set(ours) == set(ref) and set(ours) >= default  # same tags, no false ids
    for i, d in ours.items():
        assert d.refined and d.hamming is not None and d.decision_margin > 0
        assert np.abs(d.corners_px - ref[i]).max() < 1e-6  # the library's corners, our order and pixel convention


@pytest.mark.parametrize("name", ["test_image_multiple_01.png", "test_image_multiple_05.png"])
def test_real_photos_opencv_backend_refines_every_corner_or_says_so(name):
    img = cv2.imread(str(DATA / name), cv2.IMREAD_GRAYSCALE)
    ref = {d["id"]: np.asarray(d["lb-rb-rt-lt"])[::-1] - 0.5 for d in _library().detect(img)}
    dets = MarkerDetector(MarkersConfig(dictionary="tag36h11"), backend="opencv").detect(img)
    assert dets and {d.id for d in dets} <= set(ref)  # no false ids
    errs = []
    for d in dets:
        whole = np.all(d.corners_px == np.round(d.corners_px), axis=1)
        assert d.refined is not whole.any(), d  # whole-pixel corners are reported
        errs += np.linalg.norm(d.corners_px - ref[d.id], axis=1).tolist()
    assert np.median(errs) < 1.0  # same corners as AprilTag's, same order (a turned order is > 10 px off)


def _turn_deg(R0, R):
    Rr = np.asarray(R0).T @ np.asarray(R)
    return math.degrees(math.atan2(Rr[0, 2], Rr[0, 0]))


def test_rotation_set_distance_and_turn_follow_the_library_and_the_file():
    """One upright tag turned about its vertical axis by the file's angle. The
    distance agrees with the library's estimate_tag_pose, the turn from our own
    0-degree pose with the angle (sign from +-40), and none is flagged ambiguous
    that the library resolves."""
    cam = load_camera(DATA / "camera_rotation.yaml")
    mk = load_markers(DATA / "markers.yaml")
    lib = _library()
    poses, lib_R = {}, {}
    for angle in (0, -10, 10, -40, 40, 70):
        img = cv2.imread(str(DATA / f"test_image_rotation_{angle}.png"), cv2.IMREAD_GRAYSCALE)
        (d,) = MarkerDetector(mk, cam).detect(img)
        (ld,) = lib.detect(img)
        lp = lib.estimate_tag_pose(ld, 0.065, cam.fx, cam.fy, cam.cx, cam.cy)
        assert d.distance_m == pytest.approx(float(np.linalg.norm(lp["t"])), rel=0.03)
        assert d.distance_m == pytest.approx(0.21, abs=0.01)
        poses[angle], lib_R[angle] = d, lp["R"]
    sign = math.copysign(1.0, _turn_deg(poses[0].R_cam_marker, poses[40].R_cam_marker))
    errs = {a: abs(sign * _turn_deg(poses[0].R_cam_marker, d.R_cam_marker) - a) for a, d in poses.items()}
    lib_sign = math.copysign(1.0, _turn_deg(lib_R[0], lib_R[40]))
    lib_errs = {a: abs(lib_sign * _turn_deg(lib_R[0], R) - a) for a, R in lib_R.items()}
    assert np.mean(list(errs.values())) < 3.0
    for a in errs:
        assert errs[a] < lib_errs[a] + 1.0, (a, errs, lib_errs)
    assert _turn_deg(poses[0].R_cam_marker, poses[-40].R_cam_marker) * sign < 0


def test_without_a_size_ids_and_corners_but_no_metric_pose(tmp_path):
    img = cv2.imread(str(DATA / "test_image_multiple_01.png"), cv2.IMREAD_GRAYSCALE)
    cam = load_camera(DATA / "camera_multiple.yaml")
    empty = tmp_path / "markers.yaml"
    empty.write_text("# only a comment\n")
    assert load_markers(empty).size_m is None
    for mk in (MarkersConfig(dictionary="tag36h11"), load_markers(empty).model_copy(update={"dictionary": "tag36h11"})):
        dets = MarkerDetector(mk, cam).detect(img)
        assert dets and all(not d.has_pose and d.distance_m is None for d in dets)
    mk = MarkersConfig(dictionary="tag36h11", sizes_m={85: 0.065})
    dets = {d.id: d for d in MarkerDetector(mk, cam).detect(img)}
    assert dets[85].has_pose and not dets[144].has_pose


def test_other_families_name_what_the_image_holds():
    img = cv2.imread(str(DATA / "test_image_multiple_01.png"), cv2.IMREAD_GRAYSCALE)
    others = dict(backends.other_families(img, "DICT_6X6_250"))
    ref = {d["id"] for d in _library(decimate=2.0, maxhamming=0).detect(img)}
    assert set(others["tag36h11"]) == ref
    assert next(iter(backends.other_families(img, "DICT_6X6_250")))[0] == "tag36h11"


@pytest.mark.parametrize("family", [f for f in FAMILIES if f != "tag36h11"])
def test_tag36h11_photos_read_as_no_other_family(family):
    """The default error correction keeps other families from decoding real tags
    (tag16h5 with 2 corrected bits read tag36h11 tags as 16h5 ids)."""
    for name in ("test_image_multiple_01.png", "test_image_multiple_05.png", "test_image_rotation_40.png"):
        img = cv2.imread(str(DATA / name), cv2.IMREAD_GRAYSCALE)
        assert MarkerDetector(MarkersConfig(dictionary=family)).detect(img) == [], (family, name)


@pytest.mark.parametrize("name", ["test_image_multiple_01.png", "test_image_multiple_05.png"])
def test_presets_on_real_photos(name):
    """`small` (OpenCV) finds every tag the library finds at its best; `fast` (AprilTag,
    quad_decimate 2) finds what the library finds at its defaults; neither a false id."""
    img = cv2.imread(str(DATA / name), cv2.IMREAD_GRAYSCALE)
    best = {d["id"] for d in _library().detect(img)}
    default = {d["id"] for d in _library(decimate=2.0).detect(img)}
    small = {d.id for d in MarkerDetector(MarkersConfig(dictionary="tag36h11"), backend="opencv", preset="small").detect(img)}
    fast = {d.id for d in MarkerDetector(MarkersConfig(dictionary="tag36h11"), preset="fast").detect(img)}
    assert small == best
    assert fast == default and fast <= best


# ---------------------------------------------------------------------------
# Loading the library (issue 23 items 8, 9)
# ---------------------------------------------------------------------------


def test_the_library_the_extension_links_is_loaded_by_path_without_importing_the_extension():
    import subprocess
    import sys

    code = ("import sys; from pathlib import Path; from markercli import apriltag_lib as a; a._lib(); "
            "maps = Path('/proc/self/maps').read_text(); "
            "print(a._linked_library().name, 'apriltag.apriltag' in sys.modules, str(a._linked_library()) in maps)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    # the extension's NEEDED entry is libapriltag.so.3 (found beside it through RUNPATH $ORIGIN); another
    # library under that soname loaded first (pupil-apriltags) made `import apriltag` fail before
    assert p.stdout.split() == ["libapriltag.so.3", "False", "True"]


def test_a_detector_whose_defaults_do_not_read_back_is_refused_naming_the_field():
    lib = apriltag_lib._lib()
    td = lib.apriltag_detector_create()
    try:
        assert apriltag_lib._layout_problem(td.contents) is None
    finally:
        lib.apriltag_detector_destroy(td)
    shifted = apriltag_lib._Detector(nthreads=1, quad_decimate=2.0, quad_sigma=0.0, refine_edges=1,
                                     decode_sharpening=0.0, debug=0)  # as if a field had moved
    shifted.qtp.min_cluster_pixels, shifted.qtp.max_nmaxima, shifted.qtp.max_line_fit_mse = 5, 10, 10.0
    shifted.qtp.min_white_black_diff, shifted.qtp.cos_critical_rad = 5, 0.98480775
    assert apriltag_lib._layout_problem(shifted) == "decode_sharpening 0.0 (expected 0.25)"


def test_min_white_black_diff_reaches_the_library():
    """A faint print (20 grey levels between black and white) is found at the default 5 and not at 40."""
    tag = apriltag_lib.library_image("tag36h11", 7)
    faint = np.where(cv2.resize(tag, None, fx=12, fy=12, interpolation=cv2.INTER_NEAREST) > 0, 140, 120)
    img = np.full((240, 240), 140, np.uint8)
    img[24:24 + faint.shape[0], 24:24 + faint.shape[1]] = faint
    default = backends.make_backend("tag36h11", "apriltag")
    strict = backends.make_backend("tag36h11", "apriltag", overrides={"min_white_black_diff": 40})
    assert default.detector._td.contents.qtp.min_white_black_diff == 5
    assert strict.detector._td.contents.qtp.min_white_black_diff == 40
    assert default.detect(img).ids == [7]
    assert strict.detect(img).ids == []
    cfg = parse_model(MarkersConfig, {"dictionary": "tag36h11", "detector": {"apriltag": {"min_white_black_diff": 40}}},
                      "markers.yaml")
    assert MarkerDetector(cfg).detect(img) == []
