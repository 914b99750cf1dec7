"""Strapdown IMU propagation: the fuselage state a controller sees when it is given the
IMU-propagated estimate (``controller_input = "imu-propagated"``) instead of the truth.

The propagator starts from the true state at the episode start (position, velocity,
attitude and body rate at t = 0) and from then on uses only the IMU's measured specific
force ``f`` [m/s^2] and angular rate ``w`` [rad/s] (the ``ax .. gz`` columns of the
``imu`` stream, IMU frame). With ``M`` the IMU-to-fuselage mount rotation, ``r`` the IMU's
position in the fuselage frame [m], ``g`` gravity (world, z-up: (0, 0, -9.81) m/s^2) and
``T`` the time since the previous sample [s], each sample advances

- attitude: ``q <- q (x) exp(dth + dth_prev x dth / 12)`` with ``dth = M w T`` (fuselage
  frame, FLU), the exact quaternion exponential and the two-sample coning term;
- the IMU point: ``dV = R(q_mid) (dv + (dth_prev x dv + dv_prev x dth) / 12) + g T`` with
  ``dv = M f T``, ``q_mid = q (x) exp(dth / 2)`` the attitude halfway through the window
  and the two-sample sculling term; ``p_imu <- p_imu + (v_imu + dV / 2) T``,
  ``v_imu <- v_imu + dV``;

and the fuselage state is read from the IMU point by rigid-body kinematics:
``p = p_imu - R r``, ``v = v_imu - R (w_b x r)``, body rate ``w_b = M w`` (the latest
reading). Integrating the IMU point and moving to the fuselage origin afterwards accounts
for the lever arm exactly (centripetal and angular-acceleration terms included) without
differentiating the gyro. Between samples the estimate is extrapolated with the latest
reading.
"""

from __future__ import annotations

import mujoco
import numpy as np

from fwavsim.sensors.imu import ImuSensor
from fwavsim.sim.simulator import Simulator, VehicleState


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of rotation vector ``rotvec`` [rad] (exact)."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.array([1.0, *(0.5 * rotvec)])  # first order; exact to rounding here
    return np.array([np.cos(0.5 * angle), *(np.sin(0.5 * angle) / angle * rotvec)])


def _mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The quaternion product ``a (x) b`` (w, x, y, z)."""
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


def _matrix(q: np.ndarray) -> np.ndarray:
    """The rotation matrix of unit quaternion ``q`` (w, x, y, z)."""
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)
    return mat.reshape(3, 3)


class ImuPropagator:
    """Dead reckoning of the fuselage state from one IMU (see the module docstring).

    ``sensor`` is the :class:`~fwavsim.sensors.imu.ImuSensor` whose rows it integrates;
    ``lever_arm_m`` (3,) its position in the fuselage frame [m], ``mount_rotation`` (3, 3)
    the IMU-to-fuselage rotation, ``gravity_m_s2`` (3,) world gravity [m/s^2], ``dt_s``
    the physics step [s] (ticks to seconds).
    """

    def __init__(
        self,
        sensor: ImuSensor | None,
        lever_arm_m: np.ndarray,
        mount_rotation: np.ndarray,
        gravity_m_s2: np.ndarray,
        dt_s: float,
    ):
        self.sensor = sensor
        self.lever_arm = np.asarray(lever_arm_m, dtype=float)
        self.mount = np.asarray(mount_rotation, dtype=float)
        self.gravity = np.asarray(gravity_m_s2, dtype=float)
        self.dt = float(dt_s)

    @classmethod
    def for_simulator(cls, sim: Simulator, sensor: ImuSensor) -> ImuPropagator:
        """The propagator of ``sensor`` on ``sim``'s vehicle: mount from its ``imu`` site."""
        site = sim.model.site("imu")
        return cls(
            sensor, site.pos.copy(), _matrix(site.quat), sim.model.opt.gravity.copy(), sim.dt
        )

    def reset(self, state: VehicleState, tick: int) -> None:
        """Start from the true fuselage ``state`` at ``tick`` (the episode start)."""
        self.tick = tick
        self.q = np.asarray(state.quaternion_wxyz, dtype=float).copy()
        rot = _matrix(self.q)
        self.rate = np.asarray(state.angular_velocity_rad_s, dtype=float).copy()
        self.p_imu = state.position_m + rot @ self.lever_arm
        self.v_imu = state.velocity_m_s + rot @ np.cross(self.rate, self.lever_arm)
        self.force = -rot.T @ self.gravity  # unaccelerated until the first sample
        self.turn = np.zeros(3)  # the previous sample's angle [rad] and velocity [m/s] increments
        self.dv = np.zeros(3)

    def _advance(
        self, seconds: float, coning: np.ndarray | float = 0.0, sculling: np.ndarray | float = 0.0
    ) -> tuple[np.ndarray, ...]:
        """(q, p_imu, v_imu) after ``seconds`` [s] more of the latest reading, with the
        coning [rad] and sculling [m/s] corrections of the increments (fuselage frame)."""
        turn = self.rate * seconds + coning
        q_mid = _mul(self.q, quat_exp(0.5 * turn))
        dv = _matrix(q_mid) @ (self.force * seconds + sculling) + self.gravity * seconds
        q = _mul(self.q, quat_exp(turn))
        q /= np.linalg.norm(q)
        return q, self.p_imu + (self.v_imu + 0.5 * dv) * seconds, self.v_imu + dv

    def update(self, tick: int, row: np.ndarray) -> None:
        """Integrate the IMU sample ``row`` (its first six columns: specific force [m/s^2],
        rate [rad/s], IMU frame) that closes the window ending at ``tick``."""
        seconds = (tick - self.tick) * self.dt
        self.force = self.mount @ row[0:3]
        self.rate = self.mount @ row[3:6]
        turn, dv = self.rate * seconds, self.force * seconds
        # Two-sample coning and sculling terms (the rotation within the window is in q_mid).
        coning = np.cross(self.turn, turn) / 12.0
        sculling = (np.cross(self.turn, dv) + np.cross(self.dv, turn)) / 12.0
        self.q, self.p_imu, self.v_imu = self._advance(seconds, coning, sculling)
        self.turn, self.dv, self.tick = turn, dv, tick

    def state(self, tick: int) -> VehicleState:
        """The estimated fuselage state at ``tick`` (extrapolated past the last sample)."""
        q, p_imu, v_imu = self._advance((tick - self.tick) * self.dt)
        rot = _matrix(q)
        return VehicleState(
            p_imu - rot @ self.lever_arm,
            q,
            v_imu - rot @ np.cross(self.rate, self.lever_arm),
            self.rate.copy(),
        )
