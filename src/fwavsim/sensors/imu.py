"""A MEMS IMU: specific force and angular rate at the IMU site, filtered and decimated
like a real part, with the Kalibr-convention noise model (references sheet sec. 7).

Truth: MuJoCo's accelerometer and gyro at the ``imu`` site of the fuselage, every physics
step, so the wingbeat-induced body oscillation is in the signal. Each output sample at
rate ``1/T`` is the mean over the ``T / dt`` physics steps since the previous one
(``filter = "average"``: the integrate-and-dump decimation of a MEMS part, a sinc
low-pass with nulls at multiples of the output rate, and exactly the delta-velocity /
delta-angle output divided by ``T``), or the last step's value (``"none"``: point
sampling, which aliases the wingbeat harmonics above ``1/(2T)``).

Noise, per axis, at the output rate (``T`` the output period):

``meas = (I + S) R_mis true + b_on + b_k + n_k``, ``n_k ~ N(0, sigma_n^2 / T)`` (white
noise of density ``sigma_n``, or a given per-sample sigma), ``b_k = b_{k-1} +
sigma_b sqrt(T) N(0, 1)`` (bias random walk of density ``sigma_b``), ``b_on`` a turn-on
bias drawn once per episode, ``S`` = diag of scale-factor errors, ``R_mis`` a small
misalignment rotation. Optional vibration term (the seed paper: vibration noise grows
with turbulence): extra white accelerometer noise of standard deviation
``k_vib * sigma_turb`` per sample, ``sigma_turb`` the local turbulence intensity [m/s]
and ``k_vib`` [(m/s^2) / (m/s)], off by default.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from fwavsim.sensors.base import SensorClock

if TYPE_CHECKING:
    from fwavsim.config.schema import ImuConfig


@dataclass(frozen=True)
class ImuNoise:
    """Noise parameters of one IMU (SI units; densities per sqrt(Hz), Kalibr convention).

    ``*_sigma`` (per-sample white noise) replace the densities when not None.
    """

    gyro_noise_density: float = 0.0  # rad/s/sqrt(Hz)
    gyro_random_walk: float = 0.0  # rad/s^2/sqrt(Hz)
    accel_noise_density: float = 0.0  # m/s^2/sqrt(Hz)
    accel_random_walk: float = 0.0  # m/s^3/sqrt(Hz)
    gyro_sigma: float | None = None  # rad/s per sample
    accel_sigma: float | None = None  # m/s^2 per sample
    gyro_turn_on_bias: float = 0.0  # std [rad/s]
    accel_turn_on_bias: float = 0.0  # std [m/s^2]
    scale_factor_std: float = 0.0  # fraction
    misalignment_std_rad: float = 0.0
    vibration_gain: float = 0.0  # (m/s^2 per sample) per (m/s of turbulence sigma)
    source: str = ""


IMU_PRESETS: dict[str, ImuNoise] = {
    "ideal": ImuNoise(source="no noise"),
    "paper": ImuNoise(
        gyro_sigma=0.05,
        accel_sigma=0.1,
        source="seed paper sec. III-D: plain Gaussian, 0.1 m/s^2 and 0.05 rad/s per sample",
    ),
    "adis16448": ImuNoise(
        gyro_noise_density=1.6968e-4,
        gyro_random_walk=1.9393e-5,
        accel_noise_density=2.0e-3,
        accel_random_walk=3.0e-3,
        source="EuRoC MAV dataset sensor.yaml (Kalibr), references sheet sec. 7",
    ),
    "bmi088": ImuNoise(
        gyro_noise_density=2.4e-4,
        gyro_random_walk=2.0e-5,
        accel_noise_density=1.7e-3,
        accel_random_walk=2.0e-4,
        source="densities: references sheet sec. 7 (datasheet); random walks estimated "
        "(typical consumer MEMS, no datasheet value)",
    ),
    "icm-42688-p": ImuNoise(
        gyro_noise_density=4.9e-5,
        gyro_random_walk=1.0e-5,
        accel_noise_density=6.9e-4,
        accel_random_walk=1.0e-4,
        source="densities: references sheet sec. 7 (datasheet); random walks estimated "
        "(typical consumer MEMS, no datasheet value)",
    ),
}


class ImuNoiseModel:
    """The noise model of the module docstring at output period ``period_s`` [s], with its
    own generator ``rng``: turn-on bias, scale factors and misalignment are drawn here."""

    def __init__(self, noise: ImuNoise, period_s: float, rng: np.random.Generator):
        self.noise, self.period, self.rng = noise, float(period_s), rng
        n = noise
        self.white = np.array(
            [
                n.accel_sigma
                if n.accel_sigma is not None
                else n.accel_noise_density / np.sqrt(self.period)
            ]
            * 3
            + [
                n.gyro_sigma
                if n.gyro_sigma is not None
                else n.gyro_noise_density / np.sqrt(self.period)
            ]
            * 3
        )
        self.walk = np.sqrt(self.period) * np.array(
            [n.accel_random_walk] * 3 + [n.gyro_random_walk] * 3
        )
        draw = rng.standard_normal(18)
        self.turn_on = draw[0:6] * np.array([n.accel_turn_on_bias] * 3 + [n.gyro_turn_on_bias] * 3)
        self.scale = 1.0 + n.scale_factor_std * draw[6:12]
        self.misalign = [
            Rotation.from_rotvec(n.misalignment_std_rad * draw[12:15]).as_matrix(),
            Rotation.from_rotvec(n.misalignment_std_rad * draw[15:18]).as_matrix(),
        ]
        self.bias = np.zeros(6)  # the random-walk part

    def apply(self, true: np.ndarray, vibration_sigma: float = 0.0) -> tuple[np.ndarray, ...]:
        """Measurements (n, 6) for true values ``true`` (n, 6) (specific force [m/s^2],
        angular rate [rad/s]) of consecutive samples, and the total bias of each (n, 6).

        Draws 15 normals per sample in a fixed order and walks the bias sample by sample,
        so batching does not change values.
        """
        true = np.ascontiguousarray(np.atleast_2d(true), dtype=np.float64)
        z = self.rng.standard_normal((len(true), 15))
        meas, bias = np.empty_like(true), np.empty_like(true)
        _apply_noise(
            true,
            z,
            self.bias,
            self.walk,
            self.turn_on,
            self.scale,
            self.misalign[0],
            self.misalign[1],
            self.white,
            float(vibration_sigma),
            meas,
            bias,
        )
        return meas, bias


@njit(cache=True)
def _apply_noise(true, z, walk_bias, walk, turn_on, scale, mis_a, mis_g, white, vib, meas, bias):
    """The noise model of :class:`ImuNoiseModel` row by row (compiled: one sample costs a few
    microseconds instead of tens in numpy); advances ``walk_bias`` (6,) in place."""
    for k in range(true.shape[0]):
        for j in range(6):
            walk_bias[j] += z[k, j] * walk[j]
            bias[k, j] = walk_bias[j] + turn_on[j]
        for r in range(3):
            a = mis_a[r, 0] * true[k, 0] + mis_a[r, 1] * true[k, 1] + mis_a[r, 2] * true[k, 2]
            g = mis_g[r, 0] * true[k, 3] + mis_g[r, 1] * true[k, 4] + mis_g[r, 2] * true[k, 5]
            meas[k, r] = a * scale[r] + bias[k, r] + z[k, 6 + r] * white[r] + vib * z[k, 12 + r]
            meas[k, 3 + r] = g * scale[3 + r] + bias[k, 3 + r] + z[k, 9 + r] * white[3 + r]


IMU_COLUMNS = (
    [f"{q}{a}" for q in ("a", "g") for a in "xyz"]
    + [f"true_{q}{a}" for q in ("a", "g") for a in "xyz"]
    + [f"bias_{q}{a}" for q in ("a", "g") for a in "xyz"]
    + ["px", "py", "pz", "qw", "qx", "qy", "qz", "vx", "vy", "vz", "wx", "wy", "wz"]
)


class ImuSensor:
    """The IMU as a :class:`~fwavsim.sensors.base.Sensor` of stream ``imu``.

    Columns: measured specific force ``ax, ay, az`` [m/s^2] and rate ``gx, gy, gz``
    [rad/s] in the IMU frame; the same without noise (``true_*``, after the filter); the
    total bias (``bias_*``); and the fuselage ground truth at the sample tick: position
    [m], quaternion w, x, y, z (world z-up), velocity [m/s] (world) and angular velocity
    [rad/s] (body FLU).
    """

    name = "imu"
    columns = IMU_COLUMNS

    def __init__(
        self,
        noise: ImuNoise,
        clock: SensorClock,
        dt_s: float,
        rng: np.random.Generator,
        *,
        average: bool = True,
    ):
        self.noise, self.clock, self.average = noise, clock, average
        self._rng_state = rng.bit_generator.state
        self._rng = rng
        self._period = clock.period_ticks * dt_s
        self.model = ImuNoiseModel(noise, self._period, rng)

    def reset(self) -> None:
        """Back to the episode start: same draws (turn-on bias, noise) as before."""
        self._rng.bit_generator.state = self._rng_state
        self.model = ImuNoiseModel(self.noise, self._period, self._rng)

    def sample(self, sim) -> np.ndarray:
        """The row of ``columns`` now: measured, true, bias [m/s^2, rad/s], true state (SI)."""
        true = sim.read_imu(self.average)
        vib = self.noise.vibration_gain * sim.turbulence_intensity_m_s
        meas, bias = self.model.apply(true[None, :], vib)
        s = sim.base_state()
        return np.concatenate(
            [
                meas[0],
                true,
                bias[0],
                s.position_m,
                s.quaternion_wxyz,
                s.velocity_m_s,
                s.angular_velocity_rad_s,
            ]
        )


def imu_noise_from(preset: str, **overrides) -> ImuNoise:
    """The preset's noise with the non-None ``overrides`` (ImuNoise field names) applied."""
    if preset not in IMU_PRESETS:
        raise ValueError(f"unknown IMU preset {preset!r}; known: {sorted(IMU_PRESETS)}")
    return replace(IMU_PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None})


# ImuConfig fields passed to ImuNoise as they are (None: the preset's value).
IMU_OVERRIDES = (
    "gyro_noise_density",
    "gyro_random_walk",
    "accel_noise_density",
    "accel_random_walk",
    "gyro_sigma",
    "accel_sigma",
    "gyro_turn_on_bias",
    "accel_turn_on_bias",
    "scale_factor_std",
    "vibration_gain",
)


def imu_noise(imu: ImuConfig) -> ImuNoise:
    """The noise parameters of ``imu`` (:class:`~fwavsim.config.schema.ImuConfig`): its
    preset with the overrides it sets."""
    return imu_noise_from(
        imu.preset,
        **{k: getattr(imu, k) for k in IMU_OVERRIDES},
        misalignment_std_rad=None
        if imu.misalignment_std_deg is None
        else math.radians(imu.misalignment_std_deg),
    )


def imu_noise_summary(imu: ImuConfig) -> dict:
    """The noise of ``imu`` as it is simulated, for meta.json and the exports: every
    :class:`ImuNoise` field (the preset's value where the config leaves it None), and under
    ``kalibr`` the four continuous-time densities that Kalibr, VINS and OpenVINS read
    (EuRoC's ``sensor.yaml`` names). Where the preset gives a per-sample sigma instead of a
    density, the density is sigma / sqrt(rate_hz)."""
    n = imu_noise(imu)
    root_rate = math.sqrt(imu.rate_hz)
    gyro = n.gyro_noise_density if n.gyro_sigma is None else n.gyro_sigma / root_rate
    accel = n.accel_noise_density if n.accel_sigma is None else n.accel_sigma / root_rate
    return {
        **asdict(n),
        "kalibr": {
            "gyroscope_noise_density": gyro,
            "gyroscope_random_walk": n.gyro_random_walk,
            "accelerometer_noise_density": accel,
            "accelerometer_random_walk": n.accel_random_walk,
        },
    }
