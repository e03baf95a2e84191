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
from sim.wind import Wind  # noqa: F401  (re-exported: sim.dynamics.Wind)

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
        self._A_rows = tuple(tuple(float(x) for x in row) for row in self.A[1:])
        self._A_inv_rows = tuple(tuple(float(x) for x in row) for row in self.A_inv)
        self.motor_n = np.zeros(4)
        self._alpha = self.dt / (quad.motor_time_constant_s + self.dt)   # first-order motor lag per step
        self.air_ned = np.zeros(3)
        self.time_s = 0.0
        self._state = self._read()

    # -- state -------------------------------------------------------------
    def _read(self) -> RigidState:
        cid = self.client
        pos, q_xyzw = p.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(self.body, physicsClientId=cid)
        # PyBullet's own (fast) quaternion -> matrix of its FLU-in-ENU body, then FRD in NED
        R = frames.R_ned_frd_rows_from_enu_flu_rowmajor(p.getMatrixFromQuaternion(q_xyzw, physicsClientId=cid))
        wn, we, wd = ang[1], ang[0], -ang[2]
        w_body = [R[0][i] * wn + R[1][i] * we + R[2][i] * wd for i in range(3)]    # R^T w
        self._rows = R                       # for step(): the same numbers as Python floats
        self._p = (pos[1], pos[0], -pos[2])
        self._v = (lin[1], lin[0], -lin[2])
        return RigidState(np.array(self._p), np.array(self._v), np.array(R), np.array(w_body))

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
        Ai = self._A_inv_rows
        tx, ty, tz = float(torque_frd[0]), float(torque_frd[1]), float(torque_frd[2])
        base = [r[0] * thrust_n + r[1] * tx + r[2] * ty for r in Ai]
        yaw = [r[3] * tz for r in Ai]
        m = [b + y for b, y in zip(base, yaw)]
        if min(m) < 0.0 or max(m) > tmax:
            # largest yaw share that keeps every motor within range
            scale = 1.0
            for i in range(4):
                if yaw[i] > 1e-12:
                    scale = min(scale, max(0.0, (tmax - base[i]) / yaw[i]))
                elif yaw[i] < -1e-12:
                    scale = min(scale, max(0.0, -base[i] / yaw[i]))
            m = [b + scale * y for b, y in zip(base, yaw)]
        return np.array([min(max(x, 0.0), tmax) for x in m])

    def step(self, motor_cmd_n: np.ndarray) -> RigidState:
        """One physics step with motor thrust commands (4,) N; returns the new state.

        Scalar Python arithmetic on purpose: it runs 240 times a simulated second and
        numpy's per-call overhead on 3- and 4-vectors costs more than the arithmetic."""
        q = self.quad
        tmax, a = q.max_thrust_per_motor_n, self._alpha
        m = self.motor_n.tolist()
        for i, c in enumerate(motor_cmd_n.tolist() if isinstance(motor_cmd_n, np.ndarray) else motor_cmd_n):
            m[i] += a * (min(max(float(c), 0.0), tmax) - m[i])
        self.motor_n[:] = m
        (A1, A2, A3) = self._A_rows
        T = m[0] + m[1] + m[2] + m[3]
        tx = A1[0] * m[0] + A1[1] * m[1] + A1[2] * m[2] + A1[3] * m[3]
        ty = A2[0] * m[0] + A2[1] * m[1] + A2[2] * m[2] + A2[3] * m[3]
        tz = A3[0] * m[0] + A3[1] * m[1] + A3[2] * m[2] + A3[3] * m[3]
        s = self._state
        if self.wind is not None:
            self.air_ned = self.wind.step(self.dt, -self._p[2], s.v_ned_mps)
        air, v, R, kd = self.air_ned, self._v, self._rows, q.drag_n_per_mps
        # thrust along body -z, drag on the air-relative velocity; torques body -> NED
        f = [-T * R[i][2] - kd * (v[i] - float(air[i])) for i in range(3)]
        tau = [R[i][0] * tx + R[i][1] * ty + R[i][2] * tz for i in range(3)]
        cid = self.client
        p.applyExternalForce(self.body, -1, frames.enu_list_from_ned(f), frames.enu_list_from_ned(self._p),
                             p.WORLD_FRAME, physicsClientId=cid)
        p.applyExternalTorque(self.body, -1, frames.enu_list_from_ned(tau), p.WORLD_FRAME,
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
