"""A synthetic EuRoC-layout sequence for the VIO's tests: :func:`synthetic_euroc`."""

from __future__ import annotations

from pathlib import Path

import cv2
import gtsam
import numpy as np

from fwavsim.io.euroc import CAM_CSV_HEADER, IMU_CSV_HEADER
from fwavsim.studies.odometry.vio import GRAVITY_MPS2

_BOX_LO = np.array([-3.0, -2.5, 0.0])  # the textured room's walls [m]
_BOX_HI = np.array([3.0, 2.5, 3.0])
_TEX_RES_M = 0.005  # texel size [m]
_TEX_SIZE = 2048  # texels per side (wraps)
# Camera in the body (x forward, y left, z up): OpenCV axes x right, y down, z forward.
_R_BC = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
_T_BC = np.array([0.05, 0.0, 0.02])  # [m]


def _smoothstep(t: np.ndarray, t0: float, ramp: float) -> tuple[np.ndarray, ...]:
    """C2 ramp from 0 at t0 to 1 at t0 + ramp [s], with its first two time derivatives."""
    u = np.clip((t - t0) / ramp, 0.0, 1.0)
    e = u**3 * (10 - 15 * u + 6 * u**2)
    de = 30 * u**2 * (1 - u) ** 2 / ramp
    dde = 60 * u * (1 - u) * (1 - 2 * u) / ramp**2
    return e, de, dde


def _enveloped_sines(t, amp, freq_hz, phase, env) -> tuple[np.ndarray, ...]:
    """``env(t) * amp * sin(2 pi f t + phase)`` per column, with exact 1st/2nd derivatives."""
    e, de, dde = (x[:, None] for x in env)
    w = 2 * np.pi * np.asarray(freq_hz)
    arg = w * t[:, None] + phase
    s, ds, dds = amp * np.sin(arg), amp * w * np.cos(arg), -amp * w**2 * np.sin(arg)
    return e * s, de * s + e * ds, dde * s + 2 * de * ds + e * dds


def _trajectory(t: np.ndarray, rest_s: float) -> tuple[np.ndarray, ...]:
    """Body position [m], velocity [m/s], acceleration [m/s^2] in the world, R_WB, and the
    body angular velocity [rad/s], at times ``t`` [s]: at rest until ``rest_s``, then
    sinusoids of 0.3-0.6 m and 6-17 degrees ramping in over 1 s."""
    env = _smoothstep(t, rest_s, 1.0)
    p, v, a = _enveloped_sines(
        t, np.array([0.6, 0.5, 0.3]), [0.25, 0.35, 0.45], np.array([0.0, 1.0, 2.0]), env
    )
    p = p + np.array([-0.5, 0.0, 1.5])
    ang, dang, _ = _enveloped_sines(  # roll, pitch, yaw (ZYX Euler)
        t, np.array([0.1, 0.1, 0.3]), [0.3, 0.4, 0.2], np.array([0.5, 1.5, 0.0]), env
    )
    (r, pt, y), (dr, dp, dy) = ang.T, dang.T
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(pt), np.sin(pt), np.cos(y), np.sin(y)
    R = np.empty((len(t), 3, 3))
    R[:, 0] = np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], 1)
    R[:, 1] = np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], 1)
    R[:, 2] = np.stack([-sp, cp * sr, cp * cr], 1)
    omega = np.stack([dr - dy * sp, dp * cr + dy * sr * cp, -dp * sr + dy * cr * cp], 1)
    return p, v, a, R, omega


def _texture(rng: np.random.Generator) -> np.ndarray:
    """A wrapping grey texture: smooth shading under random rectangles and discs (5-25 cm)."""
    n = _TEX_SIZE
    tex = cv2.resize(rng.uniform(60, 190, (16, 16)), (n, n), interpolation=cv2.INTER_CUBIC)
    for _ in range(2500):
        x, y = rng.integers(0, n, 2)
        w, h = rng.integers(10, 50, 2)
        cv2.rectangle(
            tex, (int(x), int(y)), (int(x + w), int(y + h)), float(rng.uniform(0, 255)), -1
        )
    for _ in range(600):
        x, y = rng.integers(0, n, 2)
        cv2.circle(tex, (int(x), int(y)), int(rng.integers(5, 25)), float(rng.uniform(0, 255)), -1)
    return cv2.GaussianBlur(tex.astype(np.float32), (0, 0), 1.5)


def _render(tex, rays_c, shape, R_WC, c_W, rng) -> np.ndarray:
    """Ray-cast the textured box from camera centre ``c_W`` [m]; 8-bit grey image of
    ``shape`` (h, w). ``rays_c``: (3, h*w) float32 pixel rays in the camera frame."""
    c = c_W.astype(np.float32)[:, None]
    d = R_WC.astype(np.float32) @ rays_c  # world ray directions, one column per pixel
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ax = (np.where(d > 0, _BOX_HI[:, None], _BOX_LO[:, None]).astype(np.float32) - c) / d
    t_ax[~np.isfinite(t_ax) | (t_ax < 0)] = np.inf
    t_hit = np.minimum(np.minimum(t_ax[0], t_ax[1]), t_ax[2])
    hit = c + t_hit * d
    on_x, on_z = t_ax[0] == t_hit, t_ax[2] == t_hit
    on_y = ~on_x & ~on_z
    # In-plane coordinates of the wall hit, offset so that each wall shows its own patch.
    u = np.where(on_x, hit[1], hit[0]) + 3.0
    v = np.where(on_z, hit[1], hit[2]) + 3.0
    wall = np.where(on_x, 0, np.where(on_y, 2, 4)) + (d[0] > 0) * on_x + (d[1] > 0) * on_y
    wall = (wall + (d[2] > 0) * on_z).astype(np.float32)
    mu = ((u + 0.7 * wall) / _TEX_RES_M).reshape(shape)
    mv = ((v + 1.3 * wall) / _TEX_RES_M).reshape(shape)
    img = cv2.remap(tex, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    img += rng.normal(0.0, 1.5, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def _quat_wxyz(rot: gtsam.Rot3) -> np.ndarray:
    q = rot.toQuaternion()
    return np.array([q.w(), q.x(), q.y(), q.z()])


def _matrix_yaml(T: np.ndarray) -> str:
    return (
        "T_BS:\n  cols: 4\n  rows: 4\n  data: [" + ", ".join(f"{x:.9g}" for x in T.ravel()) + "]\n"
    )


def synthetic_euroc(
    out_dir: str | Path,
    seed: int = 0,
    duration_s: float = 10.0,
    imu_rate_hz: float = 200.0,
    cam_rate_hz: float = 20.0,
    resolution: tuple[int, int] = (320, 240),
    focal_px: float = 200.0,
    rest_s: float = 1.0,
) -> Path:
    """Write a synthetic EuRoC-layout sequence under ``out_dir``; returns its ``mav0`` path.

    A forward-looking pinhole camera (no distortion, mounted 5 cm ahead and 2 cm above the
    IMU) on a body that rests for ``rest_s`` then moves smoothly (:func:`_trajectory`) inside
    a 6 x 5 x 3 m room whose walls, floor and ceiling carry a random texture. The IMU
    (``T_BS`` identity) reads the exact specific force and body rate of the analytic
    trajectory plus constant biases (~N(0, 0.02) m/s^2, ~N(0, 0.002) rad/s, in the ground
    truth) and white noise at the sensor.yaml densities; images get 1.5 grey levels of noise.
    Ground truth at the IMU rate. Timestamps start at 1.7e18 ns like real ones.
    """
    rng = np.random.default_rng(seed)
    mav0 = Path(out_dir) / "mav0"
    for sub in ("imu0", "cam0/data", "state_groundtruth_estimate0"):
        (mav0 / sub).mkdir(parents=True, exist_ok=True)
    t0_ns = 1_700_000_000_000_000_000
    noise = {"gyro": (1.7e-4, 2.0e-5), "accel": (2.0e-3, 3.0e-3)}  # density, random walk

    n_imu = int(duration_s * imu_rate_hz) + 1
    t_imu = np.arange(n_imu) / imu_rate_hz
    p, v, a, R, omega = _trajectory(t_imu, rest_s)
    ba, bg = rng.normal(0, 0.02, 3), rng.normal(0, 0.002, 3)
    f_B = np.einsum("nji,nj->ni", R, a + np.array([0.0, 0.0, GRAVITY_MPS2]))
    sq = np.sqrt(imu_rate_hz)
    gyro = omega + bg + rng.normal(0, noise["gyro"][0] * sq, omega.shape)
    acc = f_B + ba + rng.normal(0, noise["accel"][0] * sq, f_B.shape)
    t_imu_ns = t0_ns + np.round(t_imu * 1e9).astype(np.int64)
    with (mav0 / "imu0" / "data.csv").open("w") as fh:
        fh.write(IMU_CSV_HEADER)
        for ti, g, f in zip(t_imu_ns, gyro, acc):
            fh.write(f"{ti}," + ",".join(f"{x:.9g}" for x in (*g, *f)) + "\n")
    (mav0 / "imu0" / "sensor.yaml").write_text(
        "sensor_type: imu\n" + _matrix_yaml(np.eye(4)) + f"rate_hz: {imu_rate_hz:g}\n"
        f"gyroscope_noise_density: {noise['gyro'][0]:g}\n"
        f"gyroscope_random_walk: {noise['gyro'][1]:g}\n"
        f"accelerometer_noise_density: {noise['accel'][0]:g}\n"
        f"accelerometer_random_walk: {noise['accel'][1]:g}\n"
    )
    quat = np.array([_quat_wxyz(gtsam.Rot3(Ri)) for Ri in R])
    with (mav0 / "state_groundtruth_estimate0" / "data.csv").open("w") as fh:
        fh.write(
            "#timestamp,p_x,p_y,p_z,q_w,q_x,q_y,q_z,v_x,v_y,v_z,"
            "b_w_x,b_w_y,b_w_z,b_a_x,b_a_y,b_a_z\n"
        )
        for i, ti in enumerate(t_imu_ns):
            fh.write(f"{ti}," + ",".join(f"{x:.9g}" for x in (*p[i], *quat[i], *v[i], *bg, *ba)))
            fh.write("\n")

    w, h = resolution
    cx, cy = w / 2, h / 2
    T_BC = np.eye(4)
    T_BC[:3, :3], T_BC[:3, 3] = _R_BC, _T_BC
    (mav0 / "cam0" / "sensor.yaml").write_text(
        "sensor_type: camera\n" + _matrix_yaml(T_BC) + f"rate_hz: {cam_rate_hz:g}\n"
        f"resolution: [{w}, {h}]\ncamera_model: pinhole\n"
        f"intrinsics: [{focal_px:g}, {focal_px:g}, {cx:g}, {cy:g}]\n"
        "distortion_model: radial-tangential\ndistortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n"
    )
    uu, vv = np.meshgrid(np.arange(w), np.arange(h))
    rays_c = np.stack([(uu - cx) / focal_px, (vv - cy) / focal_px, np.ones(uu.shape)])
    rays_c = rays_c.reshape(3, -1).astype(np.float32)
    tex = _texture(rng)
    t_cam = np.arange(int(duration_s * cam_rate_hz) + 1) / cam_rate_hz
    pc, _, _, Rc, _ = _trajectory(t_cam, rest_s)
    t_cam_ns = t0_ns + np.round(t_cam * 1e9).astype(np.int64)
    with (mav0 / "cam0" / "data.csv").open("w") as fh:
        fh.write(CAM_CSV_HEADER)
        for ti, pi, Ri in zip(t_cam_ns, pc, Rc):
            img = _render(tex, rays_c, (h, w), Ri @ _R_BC, pi + Ri @ _T_BC, rng)
            cv2.imwrite(str(mav0 / "cam0" / "data" / f"{ti}.png"), img)
            fh.write(f"{ti},{ti}.png\n")
    return mav0
