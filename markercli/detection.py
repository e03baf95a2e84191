"""One detected marker or board: :class:`Detection`, its derived rotations and
the CLI's JSON record of it (the field names are a contract). Frames and
units as in :mod:`markercli.detect`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from markercli import frames


@dataclass
class Detection:
    """One detected marker (or one board), and its pose when a camera is known.

    id: marker id (for a board: its ``first_id``). dictionary: canonical
    dictionary name (or the custom dictionary file). corners_px: (4, 2) image
    corners, pixel centres at integers (OpenCV), in the order top-left,
    top-right, bottom-right, bottom-left of the printed marker (for AprilTag
    families of the official image, whichever backend); for a board, its
    outline projected with the pose.
    size_m: marker side (None for a board).

    With a camera: rvec, tvec (3,): OpenCV pose, marker -> camera, metres.
    reprojection_error_px: RMS of the chosen solution. distance_m: |tvec|.
    marker_offset_frd_m (3,): marker centre in the body FRD frame
    [forward, right, down], through the camera mount and its offset.
    bearing_deg: atan2(right, forward) of that offset (clockwise, 0 ahead).
    yaw_to_align_deg: heading change in (-180, 180], clockwise positive,
    after which the body forward axis points along the marker's +X.
    euler_zyx_deg: {yaw, pitch, roll} of the thesis's FLU body relative to
    the marker (thesis eqs. 4.3.1-4.3.5). quaternion_wxyz (4,): the same
    rotation R_marker_flu. ambiguity: lower / higher reprojection error of
    the two IPPE solutions. pose_ambiguous: the chosen pose could be the
    mirror one (see the module docstring). R_body_marker (3, 3): marker axes
    in the body.

    From the detector: refined (the corner refinement ran and held: OpenCV's
    sub-pixel step, or AprilTag's edge refinement; False: OpenCV's whole-pixel
    corners, or AprilTag's line-fit corners with refine_edges off),
    decision_margin and hamming (AprilTag backend; None from OpenCV), backend.
    """

    id: int
    dictionary: str
    corners_px: NDArray[np.float64]
    size_m: float | None = None
    board: str | None = None
    marker_ids: list[int] | None = None
    tvec: NDArray[np.float64] | None = None
    reprojection_error_px: float | None = None
    distance_m: float | None = None
    marker_offset_frd_m: NDArray[np.float64] | None = None
    bearing_deg: float | None = None
    yaw_to_align_deg: float | None = None
    ambiguity: float | None = None
    pose_ambiguous: bool | None = None
    refined: bool | None = None
    decision_margin: float | None = None
    hamming: int | None = None
    backend: str | None = None
    R_cam_marker: NDArray[np.float64] | None = field(default=None, repr=False)
    _R_body_cam: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    _R_flu_cam: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    _rvec: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)
    _euler: dict[str, float] | None = field(default=None, repr=False, compare=False)
    _quat: NDArray[np.float64] | None = field(default=None, repr=False, compare=False)

    @property
    def has_pose(self) -> bool:
        return self.tvec is not None

    # Rotations in other forms are derived on first use: a flight loop reads
    # the offset and yaw_to_align_deg, and never pays for these.
    @property
    def rvec(self) -> NDArray[np.float64] | None:
        """OpenCV Rodrigues vector (3,) of R_cam_marker (marker -> camera)."""
        if self._rvec is None and self.R_cam_marker is not None:
            self._rvec = frames.rvec_from_R(self.R_cam_marker)
        return self._rvec

    @property
    def R_body_marker(self) -> NDArray[np.float64] | None:
        """(3, 3) marker axes in the FRD body frame."""
        return None if self.R_cam_marker is None else self._R_body_cam @ self.R_cam_marker

    @property
    def R_marker_flu(self) -> NDArray[np.float64] | None:
        """(3, 3) thesis eq. 4.3.1: the FLU body relative to the marker."""
        if self.R_cam_marker is None:
            return None
        return frames.R_marker_flu_thesis(self.R_cam_marker, self._R_flu_cam)

    @property
    def euler_zyx_deg(self) -> dict[str, float] | None:
        if self._euler is None and self.R_cam_marker is not None:
            yaw, pitch, roll = frames.euler_zyx_from_R(self.R_marker_flu)
            self._euler = {"yaw": math.degrees(yaw), "pitch": math.degrees(pitch), "roll": math.degrees(roll)}
        return self._euler

    @property
    def quaternion_wxyz(self) -> NDArray[np.float64] | None:
        if self._quat is None and self.R_cam_marker is not None:
            self._quat = frames.quat_wxyz_from_R(self.R_marker_flu)
        return self._quat

    def to_json(self) -> dict[str, Any]:
        """The CLI's JSON object for this detection (field names are a contract;
        pose fields are null without a camera calibration)."""

        # a number that is not finite is null: JSON has no Infinity or NaN (the inputs are bounded so that
        # none arises; this keeps every line parseable if one ever does)
        def vec(a, nd=6):
            if a is None:
                return None
            v = np.asarray(a, dtype=float).ravel()
            return [round(x, nd) for x in v.tolist()] if np.isfinite(v).all() else None

        def num(x, nd=4):
            return None if x is None or not math.isfinite(float(x)) else round(float(x), nd)

        d: dict[str, Any] = {
            "id": int(self.id),
            "dictionary": self.dictionary,
            "corners_px": [[round(u, 3), round(v, 3)] for u, v in self.corners_px.tolist()],
            "size_m": self.size_m,
            "refined": self.refined,
            "decision_margin": num(self.decision_margin, 2),
            "hamming": self.hamming,
            "backend": self.backend,
        }
        if self.board is not None:
            d["board"] = self.board
            d["marker_ids"] = [int(i) for i in (self.marker_ids or [])]
        d.update(
            rvec=vec(self.rvec),
            tvec=vec(self.tvec),
            reprojection_error_px=num(self.reprojection_error_px),
            distance_m=num(self.distance_m, 5),
            marker_offset_frd_m=vec(self.marker_offset_frd_m, 5),
            bearing_deg=num(self.bearing_deg, 3),
            yaw_to_align_deg=num(self.yaw_to_align_deg, 3),
            euler_zyx_deg=None if self.euler_zyx_deg is None
            else {k: round(float(v), 3) for k, v in self.euler_zyx_deg.items()},
            quaternion_wxyz=vec(self.quaternion_wxyz),
            ambiguity=num(self.ambiguity),
            pose_ambiguous=self.pose_ambiguous,
        )
        return d
