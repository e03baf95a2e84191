"""Wind: a steady mean plus seeded gusts (the first-order form of the Dryden model).

Mean wind like ArduPilot's SITL (libraries/SITL/SIM_Aircraft.cpp ``Aircraft::update_wind``):
``speed_mps`` (SIM_WIND_SPD) blowing FROM ``from_deg`` (SIM_WIND_DIR, clockwise from
north), without SITL's altitude profile (SIM_WIND_T 1, "no limit"): the speed is the
wind where the vehicle flies.

Gusts: SITL's SIM_WIND_TURB is white noise through a 0.98 IIR per physics tick (a
correlation time that depends on the simulation rate) along a direction re-drawn every
tick. Here the gusts follow the low-altitude Dryden turbulence model of MIL-F-8785C /
MIL-HDBK-1797 in its first-order (Gauss-Markov) form, per axis of the wind frame
(u along the mean wind, v across it, w vertical), independent of the physics rate:

- length scales (h = height above ground in feet, at least 10 ft):
  L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2;
- correlation times tau = L / V with V the vehicle's speed through the mean wind (at least 1 m/s);
- intensities: sigma_u = sigma_v = ``gust_mps``; sigma_w = sigma_u (0.177 + 0.000823 h)^0.4
  (the model's sigma_w / sigma_u; e.g. about half at 4 m).

At 4 m above ground L_u is about 30 m, so with 5 m/s of wind a gust lasts about 6 s.
``gust_tau_s``, if set, replaces every L / V by one fixed time. Frames: NED, m/s.
"""

from __future__ import annotations

import math

import numpy as np

FT_PER_M = 1.0 / 0.3048


def dryden_scales(height_m: float) -> tuple[float, float, float]:
    """(L_u = L_v in m, L_w in m, sigma_w / sigma_u) at `height_m` above ground (low-altitude Dryden)."""
    h_ft = max(height_m * FT_PER_M, 10.0)
    k = 0.177 + 0.000823 * min(h_ft, 1000.0)
    return (h_ft / k ** 1.2) / FT_PER_M, h_ft / FT_PER_M, k ** 0.4


class Wind:
    """Mean wind plus Dryden-like gusts (seeded).

    speed_mps blowing FROM `from_deg` (clockwise from north); gust_mps: the standard
    deviation of the horizontal gust; gust_tau_s: a fixed correlation time instead of
    the Dryden L / V (None).
    """

    def __init__(self, speed_mps: float, from_deg: float, gust_mps: float, rng: np.random.Generator,
                 gust_tau_s: float | None = None):
        a = math.radians(from_deg)
        #: unit vector the wind blows toward (NED), u axis of the gust frame
        self._u = np.array([-math.cos(a), -math.sin(a), 0.0])
        self._v = np.array([-self._u[1], self._u[0], 0.0])
        self.mean_ned = speed_mps * self._u
        self.speed_mps = speed_mps
        self.gust_mps = gust_mps
        self.gust_tau_s = gust_tau_s
        self.rng = rng
        self.gust_uvw = np.zeros(3)
        self.air_ned = self.mean_ned.copy()

    def step(self, dt: float, height_m: float = 4.0, v_ned_mps: np.ndarray | None = None) -> np.ndarray:
        """Advance by dt seconds at `height_m` above ground, vehicle velocity `v_ned_mps`;
        returns the air velocity (3,) NED m/s."""
        if self.gust_mps <= 0:
            return self.mean_ned
        L_uv, L_w, ratio_w = dryden_scales(height_m)
        if self.gust_tau_s is not None:
            tau_uv = tau_w = self.gust_tau_s
        else:
            if v_ned_mps is None:
                airspeed = self.speed_mps
            else:
                # against the MEAN wind: a tau that followed the gust itself would bias it
                m = self.mean_ned
                airspeed = math.sqrt((v_ned_mps[0] - m[0]) ** 2 + (v_ned_mps[1] - m[1]) ** 2 + v_ned_mps[2] ** 2)
            V = max(airspeed, 1.0)
            tau_uv, tau_w = L_uv / V, L_w / V
        g = self.gust_uvw
        n = self.rng.standard_normal(3)
        for i, (tau, sigma) in enumerate(((tau_uv, self.gust_mps), (tau_uv, self.gust_mps),
                                          (tau_w, self.gust_mps * ratio_w))):
            phi = math.exp(-dt / tau)
            g[i] = phi * g[i] + sigma * math.sqrt(1.0 - phi * phi) * n[i]
        self.air_ned = self.mean_ned + g[0] * self._u + g[1] * self._v + np.array([0.0, 0.0, g[2]])
        return self.air_ned
