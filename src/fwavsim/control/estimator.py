"""State estimates a controller can fly on instead of the truth: strapdown IMU
propagation (``controller_input = "imu-propagated"``, :class:`ImuPropagator`) and motion
capture fused with the IMU in an error-state EKF (``"mocap-ekf"``, :class:`MocapEkf`).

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

import math

import mujoco
import numpy as np

from fwavsim.control.hover import _cross
from fwavsim.sensors.imu import ImuSensor
from fwavsim.sim.simulator import Simulator, VehicleState


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of rotation vector ``rotvec`` [rad] (exact)."""
    angle = math.sqrt(rotvec[0] ** 2 + rotvec[1] ** 2 + rotvec[2] ** 2)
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
        self.v_imu = state.velocity_m_s + rot @ _cross(self.rate, self.lever_arm)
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

    def observe(self, sensor, tick: int, row: np.ndarray) -> None:
        """Take the row ``sensor`` gave at ``tick`` (the episode runner hands every row
        of every sensor): this one's IMU rows are integrated, the rest ignored."""
        if sensor is self.sensor:
            self.update(tick, row)

    def update(self, tick: int, row: np.ndarray) -> None:
        """Integrate the IMU sample ``row`` (its first six columns: specific force [m/s^2],
        rate [rad/s], IMU frame) that closes the window ending at ``tick``."""
        seconds = (tick - self.tick) * self.dt
        self.force = self.mount @ row[0:3]
        self.rate = self.mount @ row[3:6]
        turn, dv = self.rate * seconds, self.force * seconds
        # Two-sample coning and sculling terms (the rotation within the window is in q_mid).
        coning = _cross(self.turn, turn) / 12.0
        sculling = (_cross(self.turn, dv) + _cross(self.dv, turn)) / 12.0
        self.q, self.p_imu, self.v_imu = self._advance(seconds, coning, sculling)
        self.turn, self.dv, self.tick = turn, dv, tick

    def state(self, tick: int) -> VehicleState:
        """The estimated fuselage state at ``tick`` (extrapolated past the last sample)."""
        q, p_imu, v_imu = self._advance((tick - self.tick) * self.dt)
        rot = _matrix(q)
        return VehicleState(
            p_imu - rot @ self.lever_arm,
            q,
            v_imu - rot @ _cross(self.rate, self.lever_arm),
            self.rate.copy(),
        )


def _skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix ``[v]x`` of ``v`` (3,)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


# Floors of the EKF's noise [per-sample m/s^2 and rad/s; m, rad], so that an ideal IMU or
# a noiseless tracker still gives a well-posed filter.
_ACCEL_FLOOR, _GYRO_FLOOR = 0.05, 0.005
_POSITION_FLOOR, _ATTITUDE_FLOOR = 1e-4, np.radians(0.05)
# Mahalanobis gate of a mocap frame (chi-square, 6 dof; 1e-9 false-rejection odds).
MOCAP_GATE = 60.0


class MocapEkf(ImuPropagator):
    """Motion capture fused with the IMU: an error-state EKF (``controller_input =
    "mocap-ekf"``), the input FWAV labs fly their controllers on.

    Nominal state: the strapdown mechanisation of :class:`ImuPropagator` (fuselage
    attitude ``q``, the IMU point's position and velocity, world) on bias-corrected
    readings, plus the accelerometer and gyro biases ``b_a``, ``b_g`` (fuselage frame).
    Error state ``(dp, dv, dth, db_a, db_g)`` (15), ``q_true = q (x) exp(dth)``; per IMU
    sample of period ``T``, ``F = I + A T`` with ``dp' = dv``, ``dv' = -R [f]x dth - R
    db_a``, ``dth' = -[w]x dth - db_g``, and the process noise of the IMU's own model (its
    per-sample white noise integrated over ``T``, its bias random walks). A mocap frame
    (:class:`fwavsim.sensors.mocap.MocapSensor`) of the fuselage pose is applied
    ``latency_s`` after its capture, when a lab's controller would have it: its
    innovation is taken against the nominal state stored at the capture tick (the last
    IMU sample at or before it), and the correction, with the gain of the present
    covariance, is added to the present state (the standard treatment of a short
    measurement delay, exact when the error changes little over it). Position rows
    ``H = [I, 0, R [r]x, 0, 0]`` (the IMU point is ``r`` from the fuselage origin),
    attitude rows ``[0, 0, I, 0, 0]``; Joseph-form update; frames beyond a Mahalanobis
    gate (:data:`MOCAP_GATE`) are rejected and counted (:attr:`rejected`), dropped frames
    skipped. Starts from the true state (an initialised filter), as the propagator.
    """

    def __init__(
        self,
        sensor: ImuSensor,
        mocap,
        lever_arm_m: np.ndarray,
        mount_rotation: np.ndarray,
        gravity_m_s2: np.ndarray,
        dt_s: float,
    ):
        super().__init__(sensor, lever_arm_m, mount_rotation, gravity_m_s2, dt_s)
        self.mocap = mocap
        n = sensor.noise
        white = sensor.model.white  # per-sample sigma: accelerometer (3), gyro (3)
        self.accel_sigma = max(float(white[0]), _ACCEL_FLOOR)
        self.gyro_sigma = max(float(white[3]), _GYRO_FLOOR)
        self.accel_walk, self.gyro_walk = n.accel_random_walk, n.gyro_random_walk
        self.bias_std = (max(n.accel_turn_on_bias, 0.01), max(n.gyro_turn_on_bias, 1e-3))
        self.measurement_cov = np.diag(
            [max(mocap.position_sigma, _POSITION_FLOOR) ** 2] * 3
            + [max(mocap.attitude_sigma, _ATTITUDE_FLOOR) ** 2] * 3
        )
        # The history a frame still in flight may need: the latency and two mocap periods.
        self.history_ticks = mocap.latency_ticks + 2 * mocap.clock.period_ticks

    @classmethod
    def for_sensors(cls, sim: Simulator, imu: ImuSensor, mocap) -> MocapEkf:
        """The filter of ``imu`` and ``mocap`` on ``sim``'s vehicle (mount from its site)."""
        site = sim.model.site("imu")
        return cls(
            imu, mocap, site.pos.copy(), _matrix(site.quat), sim.model.opt.gravity.copy(), sim.dt
        )

    def reset(self, state: VehicleState, tick: int) -> None:
        super().reset(state, tick)
        self.bias_accel = np.zeros(3)
        self.bias_gyro = np.zeros(3)
        self.cov = np.diag(
            [1e-6] * 3
            + [0.05**2] * 3
            + [np.radians(1.0) ** 2] * 3
            + [self.bias_std[0] ** 2] * 3
            + [self.bias_std[1] ** 2] * 3
        )
        self.history: dict[int, tuple[np.ndarray, np.ndarray]] = {tick: (self.q, self.p_imu)}
        self.pending: list[tuple[int, int, np.ndarray]] = []  # (usable at, captured, row)
        self.applied = self.rejected = 0

    def observe(self, sensor, tick: int, row: np.ndarray) -> None:
        if sensor is self.sensor:
            self.update(tick, row)
        elif sensor is self.mocap and row[7] > 0.5:
            self.pending.append((tick + self.mocap.latency_ticks, tick, row.copy()))
            self._apply_due(tick)

    def update(self, tick: int, row: np.ndarray) -> None:
        """Propagate the nominal state and the covariance with the IMU sample ``row``
        closing the window ending at ``tick``, then apply the mocap frames now due."""
        seconds = (tick - self.tick) * self.dt
        corrected = np.array(row[:6], dtype=float)
        corrected[0:3] -= self.mount.T @ self.bias_accel
        corrected[3:6] -= self.mount.T @ self.bias_gyro
        super().update(tick, corrected)
        rot = _matrix(self.q)
        a = np.zeros((15, 15))
        a[0:3, 3:6] = np.eye(3)
        a[3:6, 6:9] = -rot @ _skew(self.force)
        a[3:6, 9:12] = -rot
        a[6:9, 6:9] = -_skew(self.rate)
        a[6:9, 12:15] = -np.eye(3)
        f = np.eye(15) + a * seconds
        q = np.zeros(15)
        q[3:6] = (self.accel_sigma * seconds) ** 2
        q[6:9] = (self.gyro_sigma * seconds) ** 2
        q[9:12] = self.accel_walk**2 * seconds
        q[12:15] = self.gyro_walk**2 * seconds
        self.cov = f @ self.cov @ f.T + np.diag(q)
        self.history[tick] = (self.q, self.p_imu)
        for old in [t for t in self.history if t < tick - self.history_ticks]:
            del self.history[old]
        self._apply_due(tick)

    def state(self, tick: int) -> VehicleState:
        self._apply_due(tick)
        return super().state(tick)

    def _apply_due(self, tick: int) -> None:
        """Apply every pending frame usable at ``tick``, in capture order."""
        due = [p for p in self.pending if p[0] <= tick]
        if not due:
            return
        self.pending = [p for p in self.pending if p[0] > tick]
        for _, captured, row in sorted(due, key=lambda p: p[1]):
            self._correct(captured, row)

    def _correct(self, captured: int, row: np.ndarray) -> None:
        """The EKF update with the mocap frame ``row`` captured at ``captured``."""
        stored = [t for t in self.history if t <= captured]
        if not stored:
            return  # captured before the history kept: too old to use
        q_then, p_then = self.history[max(stored)]
        rot = _matrix(q_then)
        innovation = np.zeros(6)
        innovation[0:3] = row[0:3] - (p_then - rot @ self.lever_arm)
        conj = q_then * np.array([1.0, -1.0, -1.0, -1.0])
        dq = _mul(conj, row[3:7])
        if dq[0] < 0.0:
            dq = -dq
        innovation[3:6] = 2.0 * dq[1:4]
        h = np.zeros((6, 15))
        h[0:3, 0:3] = np.eye(3)
        h[0:3, 6:9] = rot @ _skew(self.lever_arm)
        h[3:6, 6:9] = np.eye(3)
        s = h @ self.cov @ h.T + self.measurement_cov
        if innovation @ np.linalg.solve(s, innovation) > MOCAP_GATE:
            self.rejected += 1
            return
        gain = np.linalg.solve(s, h @ self.cov).T
        dx = gain @ innovation
        self.p_imu = self.p_imu + dx[0:3]
        self.v_imu = self.v_imu + dx[3:6]
        self.q = _mul(self.q, quat_exp(dx[6:9]))
        self.q /= np.linalg.norm(self.q)
        self.bias_accel = self.bias_accel + dx[9:12]
        self.bias_gyro = self.bias_gyro + dx[12:15]
        # The latest reading, re-corrected with the new biases, is what extrapolates.
        self.force = self.force - dx[9:12]
        self.rate = self.rate - dx[12:15]
        k = np.eye(15) - gain @ h
        self.cov = k @ self.cov @ k.T + gain @ self.measurement_cov @ gain.T
        self.applied += 1
