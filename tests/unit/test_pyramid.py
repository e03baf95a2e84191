"""The reduced-scale search (markercli.pyramid): on real photos and rendered 1080p
frames it finds every marker the full-resolution search finds whose narrowest
extent is at least the guaranteed side, with the full search's corners."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from markercli import pyramid
from markercli.config import MarkersConfig, load_markers
from markercli.detect import MarkerDetector
from marker_scenes import SceneMarker, distorted_camera, render_scene

DATA = Path(__file__).resolve().parents[1] / "data" / "detect"


def _grey(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)


def _check_same_as_full(markers: MarkersConfig, images, min_side_px: float, truth_ids=None) -> int:
    """Asserts the guarantee over `images`; returns how many markers it covered.
    truth_ids: the ids in the images (None: those the full search finds); the
    reduced search may find a marker the full one misses, never another id."""
    full = MarkerDetector(markers)
    reduced = MarkerDetector(markers, min_marker_side_px=min_side_px)
    assert isinstance(reduced.search, pyramid.PyramidSearch)
    covered = 0
    for img in images:
        want, got = full.find(img), reduced.find(img)
        agree = pyramid.agreement(want, got, min_side_px)
        assert None not in agree, f"missed: {agree}"
        assert all(d < 0.05 for d in agree), agree
        covered += len(agree)
        assert set(got.ids) <= (set(want.ids) if truth_ids is None else set(truth_ids))
    return covered


def test_level_keeps_the_guaranteed_side_at_ten_pixels():
    assert pyramid.level_for(None) == 0
    assert pyramid.level_for(19.9) == 0
    assert pyramid.level_for(20) == 1
    assert pyramid.level_for(1000) == pyramid.MAX_LEVEL == 1


def test_candidate_boxes_are_grown_clipped_and_merged():
    quads = np.array([[[10, 10], [30, 10], [30, 30], [10, 30]],      # near the corner: clipped at 0
                      [[40, 12], [60, 12], [60, 32], [40, 32]],      # overlaps the first once grown
                      [[300, 300], [320, 300], [320, 320], [300, 320]]], dtype=float)
    boxes = pyramid.candidate_boxes(quads, (480, 640), margin_px=28)
    assert sorted(boxes) == [(0, 0, 89, 61), (272, 272, 349, 349)]


def test_real_apriltag_photos_oblique_and_soft_tags_included(data_dir):
    markers = load_markers(DATA / "apriltag" / "markers.yaml")
    images = [_grey(p) for p in sorted((DATA / "apriltag").glob("test_image_*.png"))]
    assert _check_same_as_full(markers, images, 20.0) >= 15


def test_real_aruco_photos():
    images = [_grey(DATA / n) for n in ("singlemarkersoriginal.jpg", "choriginal.jpg")]
    assert _check_same_as_full(MarkersConfig(dictionary="DICT_6X6_250"), images, 20.0) >= 15


@pytest.mark.parametrize("min_side_px", [20.0, 60.0])
def test_rendered_1080p_frames(min_side_px):
    cam = distorted_camera(1920, 1080, 70.0)
    rng = np.random.default_rng(13)
    images = []
    for k in range(16):
        side_px = rng.uniform(min_side_px * 0.8, min_side_px * 4)
        alt_m = 0.4 * cam.fx / side_px
        m = SceneMarker(7, 0.4, rng.uniform(-0.35, 0.35) * alt_m, rng.uniform(-0.6, 0.6) * alt_m, rng.uniform(-180, 180))
        images.append(render_scene([m], cam, (0, 0, -alt_m), rng.uniform(-8, 8), rng.uniform(-8, 8),
                                   rng.uniform(-30, 30), seed=k, noise_sigma=2.0).image)
    assert _check_same_as_full(MarkersConfig(dictionary="DICT_6X6_250"), images, min_side_px, truth_ids={7}) >= 10


def test_frames_without_markers_are_searched_at_the_reduced_scale_only():
    cam = distorted_camera(1920, 1080, 70.0)
    det = MarkerDetector(MarkersConfig(dictionary="DICT_6X6_250"), min_marker_side_px=24)
    for k in range(4):
        img = render_scene([], cam, (0, 0, -6.0 - k), 2.0, -3.0, 40.0 * k, seed=k, noise_sigma=2.0).image
        assert det.detect(img) == []
    assert det.search.stats["frames"] == 4 and det.search.stats["full_searches"] == 0


def test_families_without_an_outer_black_square_keep_the_full_search():
    det = MarkerDetector(MarkersConfig(dictionary="tagStandard41h12"), min_marker_side_px=40)
    assert det.search is det.backend
    assert MarkerDetector(MarkersConfig(dictionary="tag36h11"), min_marker_side_px=40).search.level == 1


def test_markers_yaml_sets_the_side():
    mk = MarkersConfig.model_validate({"dictionary": "DICT_6X6_250", "detector": {"min_marker_side_px": 30}})
    det = MarkerDetector(mk)
    assert det.min_marker_side_px == 30 and det.search.level == 1


def test_merged_boxes_never_overlap_and_cover_every_candidate():
    rng = np.random.default_rng(5)
    centres = rng.uniform(0, 600, (80, 2))
    sides = rng.uniform(5, 40, 80)
    quads = np.stack([c + s * np.array([[-.5, -.5], [.5, -.5], [.5, .5], [-.5, .5]]) for c, s in zip(centres, sides)])
    boxes = pyramid.candidate_boxes(quads, (640, 640), margin_px=10)
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not (a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])
    for q in quads:
        (x0, y0), (x1, y1) = np.clip(q.min(axis=0), 0, 640), np.clip(q.max(axis=0), 0, 640)
        assert any(b[0] <= x0 and b[1] <= y0 and x1 <= b[2] and y1 <= b[3] for b in boxes)


def test_a_frame_full_of_candidates_gets_the_full_search():
    # a chequerboard floor: hundreds of dark squares, none a marker
    tile = np.kron((np.indices((60, 100)).sum(axis=0) % 2) * 200 + 30, np.ones((18, 18))).astype(np.uint8)
    det = MarkerDetector(MarkersConfig(dictionary="DICT_6X6_250"), min_marker_side_px=20)
    assert det.find(tile[:1080, :1800]).ids == []
    assert det.search.stats["full_searches"] == 1
