"""Rigid-body quadcopter in PyBullet (``p.DIRECT``, headless), fixed-rate physics.

The vehicle is one box-shaped rigid body with the airframe's mass and inertia
and four motors in ArduCopter's X layout. Each motor is a thrust along the
body's -z (up) with a first-order lag, plus a reaction torque about z
proportional to its thrust (propeller drag). Aerodynamic drag is linear in
the air-relative velocity (wind, with gusts). The ground is a static plane.

Frames: the simulator works in local NED at home (metres) with an FRD body.
PyBullet's world is ENU with FLU bodies; every conversion at that boundary goes
through :mod:`markercli.frames`.

Motor order (ArduCopter QUAD X): 1 front-right CCW, 2 back-left CCW,
3 front-left CW, 4 back-right CW.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from markercli import frames
from sim.config import QuadSpec

GRAVITY_MPS2 = 9.80665


@dataclass
class RigidState:
    """Vehicle state in local NED at home.

    p_ned_m (3,) position of the centre of mass (the body origin; -rest_height_m when landed), v_ned_mps (3,) velocity,
    R_ned_body (3, 3) FRD body -> NED, w_body_rps (3,) body rates (FRD, rad/s).
    """

    p_ned_m: np.ndarray
    v_ned_mps: np.ndarray
    R_ned_body: np.ndarray
    w_body_rps: np.ndarray


class Wind:
    """Mean wind plus gusts (first-order Gauss-Markov per axis, seeded).

    speed_mps blowing FROM `from_deg` (clockwise from north); gust_mps is the
    standard deviation of the gust velocity, correlated over `tau_s`.
    """

    def __init__(self, speed_mps: float, from_deg: float, gust_mps: float, rng: np.random.Generator,
                 tau_s: float = 2.0):
        a = math.radians(from_deg)
        self.mean_ned = -speed_mps * np.array([math.cos(a), math.sin(a), 0.0])
        self.gust_mps = gust_mps
        self.tau_s = tau_s
        self.rng = rng
        self.gust_ned = np.zeros(3)

    def step(self, dt: float) -> np.ndarray:
        """Advance by dt seconds; the air velocity (3,) NED m/s."""
        if self.gust_mps > 0:
            phi = math.exp(-dt / self.tau_s)
            sigma = self.gust_mps * math.sqrt(1.0 - phi * phi)
            self.gust_ned = phi * self.gust_ned + sigma * self.rng.standard_normal(3) * np.array([1.0, 1.0, 0.3])
        return self.mean_ned + self.gust_ned


class QuadDynamics:
    """The quadcopter rigid body in its own PyBullet DIRECT client.

    `step(motor_cmd)` advances one physics step of 1/physics_hz seconds with
    motor thrust commands (4,) in newtons (clipped to [0, max]).
    """

    def __init__(self, quad: QuadSpec, physics_hz: float = 240.0, heading_rad: float = 0.0,
                 wind: Wind | None = None):
        self.quad = quad
        self.dt = 1.0 / physics_hz
        self.wind = wind
        self.client = p.connect(p.DIRECT)
        cid = self.client
        p.setGravity(0, 0, -GRAVITY_MPS2, physicsClientId=cid)
        p.setTimeStep(self.dt, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSolverIterations=10, physicsClientId=cid)
        ground = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        self.ground = p.createMultiBody(0, ground, physicsClientId=cid)
        p.changeDynamics(self.ground, -1, lateralFriction=0.8, restitution=0.0, physicsClientId=cid)
        half = [s / 2.0 for s in quad.size_m]
        box = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        self.rest_height_m = half[2]
        # FLU body in ENU: heading h (clockwise from north) -> FRD R_ned_body = rot_z(h)
        R_enu_flu = frames.R_enu_flu_from_R_ned_frd(frames.rot_z(heading_rad))
        q_xyzw = frames.quat_xyzw_from_wxyz(frames.quat_wxyz_from_R(R_enu_flu))
        self.body = p.createMultiBody(quad.mass_kg, box, basePosition=[0, 0, self.rest_height_m],
                                      baseOrientation=list(q_xyzw), physicsClientId=cid)
        # FRD and FLU share the x axis and differ by a half turn about it: same diagonal inertia
        p.changeDynamics(self.body, -1, localInertiaDiagonal=list(quad.inertia_kgm2), linearDamping=0.0,
                         angularDamping=0.0, lateralFriction=0.8, restitution=0.0, physicsClientId=cid)
        a = quad.arm_length_m / math.sqrt(2.0)
        k = quad.yaw_torque_per_thrust_m
        #: motor positions (4, 3) in FRD, ArduCopter QUAD X order
        self.motor_pos_frd = np.array([[a, a, 0], [-a, -a, 0], [a, -a, 0], [-a, a, 0]], dtype=float)
        #: [thrust, tau_x, tau_y, tau_z] = A @ motor thrusts; thrust acts along -z (up)
        self.A = np.array([
            [1.0, 1.0, 1.0, 1.0],
            -self.motor_pos_frd[:, 1],
            self.motor_pos_frd[:, 0],
            [k, k, -k, -k],
        ])
        self.A_inv = np.linalg.inv(self.A)
        self.motor_n = np.zeros(4)
        self.air_ned = np.zeros(3)
        self.time_s = 0.0
        self._state = self._read()

    # -- state -------------------------------------------------------------
    def _read(self) -> RigidState:
        pos, q_xyzw = p.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        lin, ang = p.getBaseVelocity(self.body, physicsClientId=self.client)
        # PyBullet's own (fast) quaternion -> matrix of its FLU-in-ENU body
        R_enu_flu = np.array(p.getMatrixFromQuaternion(q_xyzw, physicsClientId=self.client)).reshape(3, 3)
        R_ned_body = frames.R_ned_frd_from_R_enu_flu(R_enu_flu)
        p_ned = frames.ned_from_enu(pos)
        w_body = R_ned_body.T @ frames.ned_from_enu(ang)
        return RigidState(p_ned, frames.ned_from_enu(lin), R_ned_body, w_body)

    @property
    def state(self) -> RigidState:
        return self._state

    def hover_thrust_n(self) -> float:
        return self.quad.mass_kg * GRAVITY_MPS2

    def mix(self, thrust_n: float, torque_frd: np.ndarray) -> np.ndarray:
        """Motor thrusts (4,) N for a collective thrust and body torques (3,) N m.

        Like ArduCopter's mixer, yaw gives way first when motors saturate.
        """
        tmax = self.quad.max_thrust_per_motor_n
        base = self.A_inv @ np.array([thrust_n, torque_frd[0], torque_frd[1], 0.0])
        yaw = self.A_inv[:, 3] * torque_frd[2]
        m = base + yaw
        if m.min() < 0.0 or m.max() > tmax:
            # largest yaw share that keeps every motor within range
            scale = 1.0
            for i in range(4):
                if yaw[i] > 1e-12:
                    scale = min(scale, max(0.0, (tmax - base[i]) / yaw[i]))
                elif yaw[i] < -1e-12:
                    scale = min(scale, max(0.0, -base[i] / yaw[i]))
            m = base + scale * yaw
        return np.clip(m, 0.0, tmax)

    def step(self, motor_cmd_n: np.ndarray) -> RigidState:
        """One physics step with motor thrust commands (4,) N; returns the new state."""
        q = self.quad
        cmd = np.clip(np.asarray(motor_cmd_n, dtype=float), 0.0, q.max_thrust_per_motor_n)
        alpha = self.dt / (q.motor_time_constant_s + self.dt)
        self.motor_n += alpha * (cmd - self.motor_n)
        ft = self.A @ self.motor_n
        s = self._state
        f_ned = s.R_ned_body @ np.array([0.0, 0.0, -ft[0]])
        self.air_ned = self.wind.step(self.dt) if self.wind is not None else self.air_ned
        f_ned = f_ned - q.drag_n_per_mps * (s.v_ned_mps - self.air_ned)
        tau_ned = s.R_ned_body @ ft[1:4]
        com_enu = frames.enu_from_ned(s.p_ned_m)
        cid = self.client
        p.applyExternalForce(self.body, -1, frames.enu_from_ned(f_ned).tolist(), com_enu.tolist(),
                             p.WORLD_FRAME, physicsClientId=cid)
        p.applyExternalTorque(self.body, -1, frames.enu_from_ned(tau_ned).tolist(), p.WORLD_FRAME,
                              physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
        self.time_s += self.dt
        self._state = self._read()
        return self._state

    def on_ground(self) -> bool:
        """True if the airframe touches the ground plane."""
        return len(p.getContactPoints(self.body, self.ground, physicsClientId=self.client)) > 0

    def close(self) -> None:
        if self.client is not None:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:  # already gone
                pass
            self.client = None
