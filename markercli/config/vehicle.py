"""vehicle.yaml: the vehicle as the camera sees it (the camera mount)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pydantic import Field, model_validator

from markercli import frames
from markercli.config.base import Strict, load_model

class MountAngles(Strict):
    """Camera mount as gimbal angles relative to the FRD body, degrees.

    pitch_deg = 0 looks forward, -90 straight down (image top toward the
    nose); yaw_deg turns the camera right; roll_deg about its optical axis.
    """

    pitch_deg: float = Field(-90.0, ge=-180, le=180)
    yaw_deg: float = Field(0.0, ge=-180, le=180)
    roll_deg: float = Field(0.0, ge=-180, le=180)


class VehicleConfig(Strict):
    """The vehicle as the camera sees it.

    Give the mount either as `mount` angles or as the matrix `R_body_cam`
    (3 rows of 3; maps camera vectors into the FRD body). Default: the
    thesis's down-looking camera with the image top toward the nose.
    `camera_offset_frd_m`: camera position in the body frame (usually small).
    """

    name: str = "quadcopter"
    mount: MountAngles | None = None
    R_body_cam: list[list[float]] | None = None
    camera_offset_frd_m: list[float] = [0.0, 0.0, 0.0]

    @model_validator(mode="after")
    def _mount(self) -> VehicleConfig:
        if self.mount is not None and self.R_body_cam is not None:
            raise ValueError("give either mount or R_body_cam, not both")
        if self.R_body_cam is not None:
            R = np.asarray(self.R_body_cam, dtype=float)
            if R.shape != (3, 3) or not frames.is_rotation(R, atol=1e-4):
                raise ValueError("R_body_cam must be a 3 x 3 rotation matrix (orthonormal, det +1)")
        if len(self.camera_offset_frd_m) != 3:
            raise ValueError("camera_offset_frd_m must be [forward, right, down] in metres")
        return self

    def R_body_cam_matrix(self) -> np.ndarray:
        """(3, 3) rotation camera -> FRD body."""
        if self.R_body_cam is not None:
            return frames.nearest_rotation(self.R_body_cam)
        m = self.mount or MountAngles()
        return frames.R_body_cam_from_mount(math.radians(m.pitch_deg), math.radians(m.yaw_deg), math.radians(m.roll_deg))


def load_vehicle(path: str | Path) -> VehicleConfig:
    return load_model(VehicleConfig, path, "vehicle")
