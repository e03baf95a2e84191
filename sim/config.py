"""world.yaml: the simulator's world (home, markers, distractors, wind, camera, the vehicle's
airframe and ArduCopter-like behaviour). The simulator owns this schema: the core
(markercli/ outside markercli/cli/) never imports it; the CLI loads a world with
:func:`load_world` and hands it to the simulator. Loading errors are the core's:
one line per problem naming the file and the field.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import ConfigDict, Field, field_validator, model_validator

from markercli import dictionaries
from markercli.config.base import PositiveFloat, Strict, dictionary_name, load_model, parse_model

class HomeSpec(Strict):
    lat_deg: float = Field(-35.363261, ge=-90, le=90)
    lon_deg: float = Field(149.165230, ge=-180, le=180)
    alt_m: float = Field(584.0, ge=-500, le=9000)
    heading_deg: float = Field(0.0, ge=-360, le=360)


class WorldMarker(Strict):
    """A marker placed in the world. yaw_deg: direction of its +X axis,
    clockwise from north. on_box_m: side of a box it sits on (0 = on the ground)."""

    id: int = Field(ge=0)
    dictionary: str = "DICT_6X6_250"
    size_m: PositiveFloat = 0.2
    north_m: float
    east_m: float
    yaw_deg: float = 0.0
    on_box_m: float = Field(0.0, ge=0)

    _check_dictionary = field_validator("dictionary")(lambda cls, v: dictionary_name(v))

    @model_validator(mode="after")
    def _id_in_dictionary(self) -> WorldMarker:
        if self.dictionary in dictionaries.DICTIONARY_NAMES:
            n = dictionaries.dictionary_size(self.dictionary)
            if not self.id < n:
                raise ValueError(f"id {self.id} is not in {self.dictionary} (valid ids 0 to {n - 1})")
        return self


class Distractor(Strict):
    """A box in the world that is not a marker: a size and a place."""

    north_m: float
    east_m: float
    size_m: list[PositiveFloat] = Field([1.0, 1.0, 1.0], min_length=3, max_length=3)
    yaw_deg: float = 0.0
    color_rgb: list[Annotated[float, Field(ge=0, le=1)]] = Field([0.6, 0.6, 0.6], min_length=3, max_length=3)


class WindSpec(Strict):
    """Mean wind (ArduPilot SITL's SIM_WIND_SPD / SIM_WIND_DIR) plus gusts (sim/wind.py).

    speed_mps blowing FROM from_deg (clockwise from north); gust_mps: standard deviation of
    the horizontal gust (Dryden-like, correlated over L / airspeed); gust_tau_s: a fixed
    correlation time instead (None: Dryden).
    """

    speed_mps: float = Field(0.0, ge=0, le=30)
    from_deg: float = 0.0
    gust_mps: float = Field(0.0, ge=0, le=30)
    gust_tau_s: float | None = Field(None, gt=0, le=600)


class GpsSpec(Strict):
    """The simulated GNSS receiver (sim/sensors.py): a drifting bias plus jitter, fixes at
    rate_hz that are lag_s old. Defaults: a perfect receiver; examples/world.yaml has a
    u-blox M8/M9-like one.

    drift_m: standard deviation of the bias per horizontal axis (first-order Gauss-Markov,
    correlation time drift_tau_s); noise_m: white noise of one fix per axis; rate_hz
    (SIM_GPS1_HZ); lag_s (SIM_GPS1_LAG_MS); h_acc_m: the accuracy the receiver reports.
    """

    drift_m: float = Field(0.0, ge=0, le=20)
    drift_tau_s: float = Field(60.0, gt=0, le=3600)
    noise_m: float = Field(0.0, ge=0, le=10)
    rate_hz: float = Field(5.0, ge=1, le=50)
    lag_s: float = Field(0.1, ge=0, le=1)
    h_acc_m: float = Field(0.3, gt=0, le=100)


class QuadSpec(Strict):
    """The simulated quadcopter's airframe (X configuration, FRD body).

    Defaults are a 1.5 kg, 0.46 m (motor to motor) quad like ArduPilot's SITL
    Iris: thrust/weight about 2.2, so it can climb, tilt 30 deg and hold.
    """

    mass_kg: PositiveFloat = 1.5
    inertia_kgm2: list[PositiveFloat] = Field([0.021, 0.021, 0.037], min_length=3, max_length=3)
    arm_length_m: PositiveFloat = 0.23
    max_thrust_per_motor_n: PositiveFloat = 8.0
    motor_time_constant_s: float = Field(0.03, gt=0, le=0.5)
    yaw_torque_per_thrust_m: PositiveFloat = 0.016
    drag_n_per_mps: float = Field(0.25, ge=0)
    size_m: list[PositiveFloat] = Field([0.35, 0.35, 0.1], min_length=3, max_length=3)

    @model_validator(mode="after")
    def _can_hover(self) -> QuadSpec:
        if 4 * self.max_thrust_per_motor_n < 1.2 * self.mass_kg * 9.80665:
            raise ValueError("4 x max_thrust_per_motor_n must be at least 1.2 x the weight (mass_kg x 9.81) to fly")
        return self


class SimSpec(Strict):
    """How the embedded simulator behaves (ArduCopter-like timing and parameters).

    boot_s: sim seconds before the vehicle accepts mode changes and arming
    (GPS 3D fix, home set). ekf_ready_s: when the EKF starts using GPS; a
    take-off before it FAILs like ArduCopter's. WPNAV-like speeds in m/s,
    acceleration m/s^2, radius m. rtl_alt_m: RTL climbs to this height above
    home first (RTL_ALT). fs_gcs_enable: 0 off, else FS_GCS_ENABLE's action (sim.gcs_failsafe) after
    fs_gcs_timeout_s without traffic from the ground station, system id SYSID_MYGCS = 255
    (sim.gcs_traffic). signing_passphrase / signing_key_file (a file holding the passphrase,
    readable by its owner only; relative to the current folder): the vehicle requires MAVLink 2
    signing with the key SHA-256(passphrase) (sim.signing). heartbeat_as: send another
    autopilot's HEARTBEAT (px4, arduplane, rover), to test that clients refuse it.
    """

    boot_s: float = Field(20.0, ge=0, le=600)
    ekf_ready_s: float = Field(40.0, ge=0, le=600)
    physics_hz: float = Field(240.0, ge=100, le=1000)
    sysid: int = Field(1, ge=1, le=255)
    wpnav_speed_mps: float = Field(10.0, gt=0, le=20)   # AC_WPNav.cpp WPNAV_WP_SPEED_CMS 1000
    wpnav_speed_up_mps: float = Field(2.5, gt=0, le=10)
    wpnav_speed_dn_mps: float = Field(1.5, gt=0, le=10)
    wpnav_accel_mps2: float = Field(2.5, gt=0, le=10)
    wpnav_radius_m: float = Field(2.0, gt=0, le=100)
    angle_max_deg: float = Field(30.0, ge=10, le=80)
    yaw_rate_deg_s: float = Field(60.0, gt=0, le=360)
    land_speed_mps: float = Field(0.5, gt=0, le=5)
    land_alt_low_m: float = Field(10.0, ge=0, le=100)
    rtl_alt_m: float = Field(15.0, ge=0, le=300)
    rtl_loiter_s: float = Field(5.0, ge=0, le=300)
    disarm_delay_s: float = Field(10.0, ge=0, le=127)
    fs_gcs_enable: Literal[0, 1, 2, 3, 4, 5, 6, 7] = 0
    fs_gcs_timeout_s: float = Field(5.0, gt=0, le=120)
    wp_yaw_behavior: Literal[0, 1, 2, 3] = 2
    precland_enabled: bool = True
    signing_passphrase: str | None = Field(None, min_length=1)
    signing_key_file: str | None = Field(None, min_length=1)
    heartbeat_as: Literal["arducopter", "px4", "arduplane", "rover"] = "arducopter"
    quad: QuadSpec = QuadSpec()

    def signing_key(self) -> bytes | None:
        """The 32-byte signing key the vehicle requires, None without one (InputError for a
        key file that is missing, empty or readable by others)."""
        from markercli.mavlink import signing

        if self.signing_key_file is not None:
            return signing.load_key_file(self.signing_key_file)
        if self.signing_passphrase is not None:
            return signing.key_from_passphrase(self.signing_passphrase)
        return None

    @model_validator(mode="after")
    def _order(self) -> SimSpec:
        if self.ekf_ready_s < self.boot_s:
            raise ValueError("ekf_ready_s must not be earlier than boot_s")
        if self.signing_passphrase is not None and self.signing_key_file is not None:
            raise ValueError("give signing_passphrase or signing_key_file, not both")
        return self


class WorldConfig(Strict):
    home: HomeSpec = HomeSpec()
    markers: list[WorldMarker] = []
    distractors: list[Distractor] = []
    wind: WindSpec = WindSpec()
    gps: GpsSpec = GpsSpec()
    #: older world files: a bias of this standard deviation (30 s correlation), no jitter, no lag;
    #: only when `gps` is not given
    gps_noise_m: float | None = Field(None, ge=0, le=20)
    seed: int = Field(0, ge=0)
    ground_texture: Literal["grass", "checker", "plain"] = "grass"
    renderer: Literal["fast", "tiny"] = "fast"
    camera_hfov_deg: float = Field(60.0, gt=1, lt=179)
    camera_width: int = Field(640, gt=0, le=8192)   # rendered every frame: 8K is plenty
    camera_height: int = Field(480, gt=0, le=8192)
    camera_rate_hz: float = Field(10.0, gt=0, le=120)
    #: frames are delivered this long after they were taken (their time_s is the capture time)
    camera_latency_s: float = Field(0.0, ge=0, le=2)
    camera_distortion: list[float] = [0.0, 0.0, 0.0, 0.0, 0.0]
    sim: SimSpec = SimSpec()

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    @model_validator(mode="before")
    @classmethod
    def _legacy_gps_noise(cls, data):
        """`gps_noise_m: X` (older world files) without `gps:` means a 30 s drift of X, no jitter, no lag."""
        if isinstance(data, dict) and data.get("gps") is None and isinstance(data.get("gps_noise_m"), (int, float)) \
                and data["gps_noise_m"] > 0:
            data = {**data, "gps": {"drift_m": data["gps_noise_m"], "drift_tau_s": 30.0, "lag_s": 0.0}}
        return data

    @field_validator("camera_distortion")
    @classmethod
    def _distortion(cls, v: list[float]) -> list[float]:
        if len(v) not in (4, 5, 8):
            raise ValueError(f"expected 4, 5 or 8 OpenCV coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]]), got {len(v)}")
        if not all(math.isfinite(x) for x in v):
            raise ValueError("coefficients must be finite numbers")
        return v


def load_world(path: str | Path) -> WorldConfig:
    return load_model(WorldConfig, path, "world")


def shipped_world(source: str = "shipped examples/world.yaml") -> WorldConfig:
    """The shipped thesis scenario (examples/world.yaml)."""
    import yaml

    from markercli.project_init import example_text

    return parse_model(WorldConfig, yaml.safe_load(example_text("world.yaml")), source)
