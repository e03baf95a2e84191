"""Marker and board pose from image corners, and the choice between the two
IPPE solutions (rules in :mod:`markercli.detect`'s docstring).

:class:`PoseSolver` holds the camera (K, distortion), the mount (R_body_cam,
camera offset in FRD, metres) and the choice rule; it fills a
:class:`~markercli.detection.Detection`'s pose fields. Frames: camera =
OpenCV, body = FRD, marker = x right, y to the printed top, z out of the print.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from markercli import frames
from markercli.config import Camera
from markercli.detection import Detection
from markercli.ippe import ippe_square

_UP_NED = np.array([0.0, 0.0, -1.0])

#: lower / higher reprojection error of the two IPPE solutions from which a pose
#: chosen by the lower error alone is reported as ambiguous
AMBIGUOUS_RATIO = 0.5

POSE_PRIORS = ("auto", "flat", "lowest_error")

_EYE = np.eye(3)
_NO_DIST = np.zeros(5)
_UNIT_SQUARE = frames.marker_object_points(1.0)


def angle_deg(Ra, Rb) -> float:
    """Angle of the rotation between two rotation matrices (9 floats or (3, 3)), degrees."""
    A = np.asarray(Ra, dtype=float).reshape(3, 3)
    B = np.asarray(Rb, dtype=float).reshape(3, 3)
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(A.T @ B)) - 1.0) / 2.0))))


@dataclass(frozen=True)
class FrameContext:
    """Per-frame constants: "up" in the camera frame (3,), R_level_cam (3, 3)
    (camera -> heading-aligned level frame) for yaw_to_align, the first two rows
    of R_level_cam as 6 plain floats for the fast path, and whether the flat prior applies.

    yaw_flat: no attitude is known, so yaw_to_align assumes a level vehicle; the markers lie flat
    and the pose is the lower-error solution: yaw_to_align is then read from the solution a flat
    marker under a level vehicle gives (the flat prior), the one consistent with its own assumption
    (issue 23: on clean renders the lower-error solution's yaw was up to 12 deg off)."""

    up_cam: NDArray[np.float64]
    R_level_cam: NDArray[np.float64]
    R_level_cam_xy_flat: list[float]
    flat: bool
    yaw_flat: bool = False


def polish_normalised(c8: list[float], R, t) -> tuple[tuple[float, ...], tuple[float, float, float], float]:
    """Levenberg-Marquardt (cv2.solvePnPRefineLM) from an IPPE solution of the unit
    square on normalised corners: (R 9 floats, t 3 floats, RMS error per coordinate)."""
    img = np.array(c8, dtype=np.float64).reshape(4, 2)
    rvec = cv2.Rodrigues(np.array(R, dtype=np.float64).reshape(3, 3))[0]
    rvec, tvec = cv2.solvePnPRefineLM(_UNIT_SQUARE, img, _EYE, _NO_DIST, rvec,
                                      np.array(t, dtype=np.float64).reshape(3, 1))
    Rm = cv2.Rodrigues(rvec)[0]
    p = _UNIT_SQUARE @ Rm.T + tvec.ravel()
    e = math.sqrt(float(np.mean((p[:, :2] / p[:, 2:3] - img) ** 2)))
    return tuple(Rm.ravel().tolist()), tuple(tvec.ravel().tolist()), e


class PoseSolver:
    """Pose of markers (IPPE_SQUARE) and boards (IPPE + LM) for one camera and mount.

    camera: the calibration. R_body_cam (3, 3): camera -> FRD body.
    p_body_cam_m (3,): camera position in the body, metres. pose_prior,
    flat_reject_ratio, flat_reject_px, pose_backend, on_ground: the choice
    rule and the solver (see :class:`markercli.detect.MarkerDetector`)."""

    def __init__(self, camera: Camera, R_body_cam, p_body_cam_m, *, pose_prior: str, pose_backend: str,
                 flat_reject_ratio: float, flat_reject_px: float, on_ground: bool):
        self.R_body_cam = np.asarray(R_body_cam, dtype=float)
        self.p_body_cam_m = np.asarray(p_body_cam_m, dtype=float)
        self.R_flu_cam = frames.R_flu_frd @ self.R_body_cam
        self.pose_prior, self.pose_backend, self.on_ground = pose_prior, pose_backend, on_ground
        self.flat_reject_ratio, self.flat_reject_px = float(flat_reject_ratio), float(flat_reject_px)
        # the camera's view of "up" for a level vehicle; attitude-dependent otherwise
        up_level = self.R_body_cam.T @ _UP_NED
        self._ctx_level = FrameContext(up_level, self.R_body_cam.copy(), self.R_body_cam[:2].ravel().tolist(),
                                       pose_prior == "flat", yaw_flat=pose_prior == "auto" and on_ground)
        self._ctx_level_flat = FrameContext(up_level, self._ctx_level.R_level_cam, self._ctx_level.R_level_cam_xy_flat,
                                            True)
        self._Rb = self.R_body_cam.ravel().tolist()
        self._ob = self.p_body_cam_m.tolist()
        self.K = np.ascontiguousarray(camera.K, dtype=np.float64)
        self.dist = np.ascontiguousarray(camera.dist, dtype=np.float64).reshape(-1, 1)
        self.f_px = math.sqrt(camera.fx * camera.fy)

    def frame_context(self, attitude_rad: tuple[float, float] | None) -> FrameContext:
        """The :class:`FrameContext` for a vehicle (roll, pitch) in radians (None: level, no attitude known)."""
        if attitude_rad is None:
            return self._ctx_level
        roll, pitch = attitude_rad
        R_level_cam = frames.R_level_body_from_attitude(roll, pitch) @ self.R_body_cam
        # the level frame's z is down, so "up" in the camera is -(third row of R_level_cam)
        up = -R_level_cam[2]
        flat = self.pose_prior == "flat" or (self.pose_prior == "auto" and self.on_ground)
        return FrameContext(up, R_level_cam, R_level_cam[:2].ravel().tolist(), flat)

    def solve_markers(self, dets: list[Detection], corners_px: NDArray[np.float64], ctx: FrameContext) -> None:
        """Fill the pose of each of `dets` (sized markers) from its (4, 2) pixel corners in `corners_px` (N, 4, 2)."""
        if self.pose_backend == "opencv":
            for det, c in zip(dets, corners_px):
                self.marker_pose(det, c, ctx)
            return
        und = cv2.undistortPoints(np.asarray(corners_px).reshape(-1, 1, 2),
                                  self.K, self.dist).reshape(-1, 8).tolist()
        for det, c8 in zip(dets, und):
            self.fast_pose(det, c8, ctx)

    def _fast_choice(self, sols, ctx: FrameContext) -> tuple[bool, float]:
        """Whether the first of the two IPPE solutions is chosen, and the ambiguity (lower / higher error)."""
        (Ra, _, ea), (Rb, _, eb) = sols
        hi = ea if ea > eb else eb
        ambiguity = (eb if ea > eb else ea) / hi if hi > 0 else 1.0
        if not ctx.flat:
            return ea <= eb, ambiguity
        u0, u1, u2 = ctx.up_cam.tolist()
        first = Ra[2] * u0 + Ra[5] * u1 + Ra[8] * u2 >= Rb[2] * u0 + Rb[5] * u1 + Rb[8] * u2
        e_i, e_j = (ea, eb) if first else (eb, ea)
        if e_i > self.flat_reject_ratio * e_j and e_i * self.f_px > self.flat_reject_px:
            first = not first
        return first, ambiguity

    def fast_pose(self, det: Detection, c8: list[float], ctx: FrameContext) -> None:
        """Pose from undistorted normalised corners `c8` (8 floats) with the
        float IPPE; same choice rule as :meth:`choose`."""
        sols = ippe_square(c8)
        first, ambiguity = self._fast_choice(sols, ctx)
        R, t, e = sols[0] if first else sols[1]
        chosen_first, ambiguous = first, False
        if not ctx.flat:
            # IPPE is a closed form, not the least-squares pose: with no prior to pick the
            # solution, polish it (real upright tags, bench/real_photos.py: turn error near
            # face-on halved). The flat prior keeps the closed form (bench/pose_accuracy.py,
            # and the flight loop's time)
            R, t, e = polish_normalised(c8, R, t)
        if not ctx.flat and ambiguity >= AMBIGUOUS_RATIO:
            # near face-on both IPPE solutions often polish to the same pose: then it is not ambiguous
            R2, t2, e2 = polish_normalised(c8, *(sols[1] if first else sols[0])[:2])
            if angle_deg(R, R2) > 2.0 and min(e, e2) >= AMBIGUOUS_RATIO * max(e, e2):
                ambiguous = True
                if e2 < e:
                    R, t, e, chosen_first = R2, t2, e2, not first
        R_yaw = R
        if ctx.yaw_flat and self._fast_choice(sols, self._ctx_level_flat)[0] != chosen_first:
            R_yaw = (sols[1] if chosen_first else sols[0])[0]  # the flat solution's, as a level vehicle sees it
        size = det.size_m
        tx, ty, tz = t[0] * size, t[1] * size, t[2] * size
        f0, f1, f2 = frames.body_from_cam_flat(self._Rb, self._ob, (tx, ty, tz))
        det.tvec = np.array((tx, ty, tz))
        det.reprojection_error_px = e * self.f_px
        det.distance_m = math.sqrt(tx * tx + ty * ty + tz * tz)
        det.marker_offset_frd_m = np.array((f0, f1, f2))
        det.bearing_deg = math.degrees(math.atan2(f1, f0))
        det.yaw_to_align_deg = frames.wrap_180(math.degrees(frames.level_heading_rad_of_x(ctx.R_level_cam_xy_flat,
                                                                                          R_yaw)))
        det.ambiguity = ambiguity
        det.pose_ambiguous = ambiguous
        det.R_cam_marker = np.array(R).reshape(3, 3)
        det._R_body_cam = self.R_body_cam
        det._R_flu_cam = self.R_flu_cam

    def choose(self, rvecs, errs, ctx: FrameContext):
        """Index of the chosen IPPE solution, its R_cam_marker, and the ambiguity (lower/higher error)."""
        R0 = cv2.Rodrigues(rvecs[0])[0]
        if len(rvecs) == 1:
            return 0, R0, 0.0
        e0, e1 = float(errs[0, 0]), float(errs[1, 0])
        hi = max(e0, e1)
        ambiguity = min(e0, e1) / hi if hi > 0 else 1.0
        R1 = cv2.Rodrigues(rvecs[1])[0]
        if not ctx.flat:
            i = 0 if e0 <= e1 else 1
        else:
            up = ctx.up_cam
            i = 0 if R0[:, 2] @ up >= R1[:, 2] @ up else 1
            e_i, e_j = (e0, e1) if i == 0 else (e1, e0)
            # the image itself rules the flat solution out (a marker that is not lying
            # flat, or a tilted hand-held camera): its error is far above the other's
            if e_i > self.flat_reject_ratio * e_j and e_i > self.flat_reject_px:
                i = 1 - i
        return i, (R0 if i == 0 else R1), ambiguity

    def marker_pose(self, det: Detection, c: NDArray[np.float64], ctx: FrameContext) -> None:
        """Pose with cv2.solvePnPGeneric from (4, 2) pixel corners (the reference solver)."""
        obj = _UNIT_SQUARE * det.size_m
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, c, self.K, self.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not n:
            return
        i, R_cam_marker, ambiguity = self.choose(rvecs, errs, ctx)

        def polish(k):
            r, t = cv2.solvePnPRefineLM(obj, c, self.K, self.dist, rvecs[k].copy(), tvecs[k].copy())
            proj, _ = cv2.projectPoints(obj, r, t, self.K, self.dist)
            return r.ravel(), t.ravel(), float(np.sqrt(np.mean((proj.reshape(-1, 2) - c) ** 2)))

        rvec, tvec, err = polish(i) if not ctx.flat else (rvecs[i].ravel(), tvecs[i].ravel(), float(errs[i, 0]))
        chosen, ambiguous = i, False
        if not ctx.flat and len(rvecs) > 1 and ambiguity >= AMBIGUOUS_RATIO:
            r2, t2, e2 = polish(1 - i)
            if (angle_deg(cv2.Rodrigues(rvec)[0], cv2.Rodrigues(r2)[0]) > 2.0
                    and min(err, e2) >= AMBIGUOUS_RATIO * max(err, e2)):
                ambiguous = True
                if e2 < err:
                    rvec, tvec, err, chosen = r2, t2, e2, 1 - i
        R = cv2.Rodrigues(rvec)[0]
        R_yaw = R
        if ctx.yaw_flat and len(rvecs) > 1 and (i_flat := self.choose(rvecs, errs, self._ctx_level_flat)[0]) != chosen:
            R_yaw = cv2.Rodrigues(rvecs[i_flat])[0]  # the flat solution's, as a level vehicle sees it
        self.fill_pose(det, rvec, tvec, R, err, ambiguity, ctx, R_yaw)
        det.pose_ambiguous = ambiguous

    def fill_pose(self, det: Detection, rvec, tvec, R_cam_marker, err: float, ambiguity: float,
                  ctx: FrameContext, R_yaw=None) -> None:
        """Set `det`'s pose fields from an OpenCV pose (rvec, tvec (3,), metres) and its RMS error (px).
        R_yaw (3, 3): the R_cam_marker yaw_to_align is read from (default R_cam_marker; see FrameContext)."""
        offset = self.R_body_cam @ tvec + self.p_body_cam_m
        det._rvec = rvec
        det.tvec = tvec
        det.reprojection_error_px = err
        det.distance_m = math.sqrt(float(tvec @ tvec))
        det.marker_offset_frd_m = offset
        det.bearing_deg = math.degrees(math.atan2(offset[1], offset[0]))
        # = frames.yaw_to_align_rad(R_body_marker, roll, pitch), with R_level_cam computed once per frame
        x_level = ctx.R_level_cam @ (R_cam_marker if R_yaw is None else R_yaw)[:, 0]
        det.yaw_to_align_deg = frames.wrap_180(math.degrees(frames.heading_rad_of(x_level)))
        det.ambiguity = ambiguity
        det.pose_ambiguous = False
        det.R_cam_marker = R_cam_marker
        det._R_body_cam = self.R_body_cam
        det._R_flu_cam = self.R_flu_cam
