"""A monocular visual-inertial odometry (VIO) baseline on GTSAM, reading the EuRoC/ASL layout.

No VINS-Fusion, OpenVINS or Basalt is installable here, so the odometry study compares
against this: a textbook keyframe VIO built from GTSAM's parts, meant to be simple enough to
trust and to describe in one paragraph.

**Input** (:func:`fwavsim.io.euroc.load_euroc`): ``mav0/imu0`` (``data.csv``: ``t_ns,
w[rad/s], a[m/s^2]``, specific force in the IMU frame; ``sensor.yaml``: noise densities),
``mav0/cam0`` (``data.csv`` of PNG names, ``sensor.yaml``: pinhole intrinsics,
radial-tangential distortion, ``T_BS`` camera-to-body) and, optionally,
``mav0/state_groundtruth_estimate0``. The body frame B is the IMU frame (a non-identity IMU
``T_BS`` is folded into the camera extrinsics). Malformed input raises :class:`ValueError`
naming the file.

**Front end.** KLT on every camera frame: ``goodFeaturesToTrack`` re-detection outside a
``min_distance_px`` mask around live tracks up to ``max_features``, pyramidal LK with a
forward-backward check, a fundamental-matrix RANSAC on the undistorted points, then
``cv2.undistortPoints`` to undistorted pixel coordinates. A rolling-shutter camera
(``readout_s`` > 0, rows read top to bottom around the stamp) has each point rotated to
where the camera at the stamp sees it, with the gyro integrated between the row's time and
the stamp (first order: the translation in that time is left).

**Back end.** A sliding window of the last ``window`` keyframes (every ``keyframe_every``-th
camera frame), each with pose ``x``, velocity ``v`` and IMU bias ``b``; the graph holds

* ``CombinedImuFactor`` between consecutive keyframes (``PreintegrationCombinedParams.
  MakeSharedU(9.81)``, z up). The sensor.yaml densities are continuous-time spectral
  densities, which is what GTSAM's covariances are (it divides by the sample interval
  itself): accelerometer/gyroscope covariance = (noise density x ``imu_noise_scale``)^2 in
  (m/s^2)^2/Hz and (rad/s)^2/Hz, bias covariances = (random walk x ``imu_noise_scale``)^2 in
  (m/s^3)^2/Hz and (rad/s^2)^2/Hz;
* one ``SmartProjectionPoseFactorCal3_S2`` per feature track seen in >= ``min_track_obs``
  window keyframes (landmark eliminated by Schur complement, ``body_P_sensor`` = camera in
  the IMU frame, ``pixel_sigma`` isotropic, zero contribution when degenerate or when the
  triangulated point reprojects worse than ``outlier_px``);
* the marginal prior of everything marginalised so far.

Each keyframe re-solves the whole window with Levenberg-Marquardt from the IMU prediction.
Our own window rather than GTSAM's fixed-lag smoothers: those marginalise a smart factor
whole when its oldest pose leaves, after which the track can get no new observations (a
factor inside the smoother cannot grow), so long tracks would either stop contributing or
be counted twice. **Marginalisation** (after VINS-Mono) of the oldest keyframe: the prior,
its IMU factor and the smart factors of the tracks it observes are linearised at the current
estimate and its x, v, b eliminated (Schur complement, ``eliminatePartialSequential``); the
dense Gaussian left on the remaining keyframes becomes a ``LinearContainerFactor``. Those
tracks restart from the next keyframe, so no observation is counted twice. The prior stays
linearised where it was made; the other factors are relinearised at every solve (no
first-estimate Jacobians).

**Initialisation** (``init="imu"``): the vehicle at rest or near hover at the first camera
frame; roll and pitch from the mean specific force over the first ``init_s`` (averaging out
flapping vibration), yaw 0, position 0, velocity 0, biases 0: the VIO's own world frame,
z up. ``init="groundtruth"``: the first ground-truth pose and velocity (nearest ground-truth
sample to the first camera frame), biases 0; the world is then the ground truth's.

**Output**: the body (IMU) pose in the VIO's world frame at every camera frame from the
first, causal (the newest keyframe's estimate right after its solve; non-keyframes by IMU
prediction from the last keyframe); frames before the first IMU sample (and, for
``init="groundtruth"``, the first ground-truth sample) are skipped.
**Lost**: fewer than ``min_tracks`` tracks, an
optimiser exception, a non-finite estimate or a speed above ``max_speed_mps`` stop the run
there; the trajectory before that frame is kept and ``lost_t_ns`` is the frame's time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import gtsam
import numpy as np

from fwavsim.io.euroc import EurocSequence, load_euroc

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class VioParams:
    """Settings of :func:`run_vio`; lengths in pixels [px], times in seconds [s]."""

    window: int = 12  # keyframes in the sliding window
    keyframe_every: int = 1  # every n-th camera frame is a keyframe
    max_features: int = 150  # tracks kept
    min_distance_px: float = 12.0  # between detected corners
    quality_level: float = 0.01  # goodFeaturesToTrack, relative to the best corner
    klt_window_px: int = 21
    klt_levels: int = 3
    fb_error_px: float = 1.0  # forward-backward KLT error above which a track is dropped
    ransac_px: float = 1.0  # fundamental-matrix RANSAC threshold
    min_tracks: int = 15  # fewer live tracks: lost
    min_track_obs: int = 3  # window keyframes a track needs to enter the graph
    pixel_sigma: float = 1.0  # feature measurement noise [px]
    outlier_px: float = 5.0  # smart-factor reprojection outlier threshold [px]
    landmark_max_m: float = 50.0  # triangulations farther than this are degenerate [m]
    imu_noise_scale: float = 1.0  # multiplies all four sensor.yaml IMU figures
    init: str = "imu"  # "imu" or "groundtruth"
    init_s: float = 0.3  # accelerometer averaging window for init="imu" [s]
    init_sigma_rp_rad: float = 0.02  # prior on roll and pitch [rad]
    init_sigma_v_mps: float = 0.1  # prior on the initial velocity [m/s]
    init_sigma_ba_mps2: float = 0.1  # prior on the accelerometer bias [m/s^2]
    init_sigma_bg_radps: float = 0.01  # prior on the gyroscope bias [rad/s]
    max_speed_mps: float = 20.0  # faster: lost
    lm_iterations: int = 10
    # Rolling shutter: rows read out top to bottom over this time [s] around the image's
    # stamp (the middle row's time); each feature is rotated to the stamp with the gyro.
    # 0: a global shutter (EuRoC's cameras).
    readout_s: float = 0.0


@dataclass
class VioResult:
    """A VIO run: poses of the body (IMU) frame in the VIO's world frame (z up)."""

    t_ns: np.ndarray  # (n,) int64, camera frame times [ns]
    positions_m: np.ndarray  # (n, 3) [m]
    quat_xyzw: np.ndarray  # (n, 4) unit quaternion, body to world
    ms_per_frame: np.ndarray  # (n,) wall time spent on each camera frame [ms]
    lost: bool
    lost_t_ns: int | None  # camera frame time at which tracking was lost [ns]
    frames: int  # camera frames in the sequence


# --------------------------------------------------------------------------- front end


class _Tracker:
    """KLT feature tracks; returns ids and undistorted pixel coordinates per frame."""

    def __init__(self, p: VioParams, seq: EurocSequence) -> None:
        self.p = p
        fx, fy, cx, cy = seq.intrinsics
        self.K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        self.dist = seq.distortion.astype(float)
        self.prev: np.ndarray | None = None
        self.pts = np.zeros((0, 2), np.float32)
        self.ids = np.zeros(0, np.int64)
        self.next_id = 0
        self.lk = {
            "winSize": (p.klt_window_px, p.klt_window_px),
            "maxLevel": p.klt_levels,
            "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
        }

    def _undistort(self, pts: np.ndarray) -> np.ndarray:
        if len(pts) == 0:
            return pts.astype(float)
        und = cv2.undistortPoints(pts.reshape(-1, 1, 2), self.K, self.dist, P=self.K)
        return und.reshape(-1, 2).astype(float)

    def step(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Track into grey ``img``: the live tracks' ids and undistorted coordinates [px]."""
        p = self.p
        h, w = img.shape
        if self.prev is not None and len(self.pts):
            nxt, st, _ = cv2.calcOpticalFlowPyrLK(self.prev, img, self.pts, None, **self.lk)
            back, st2, _ = cv2.calcOpticalFlowPyrLK(img, self.prev, nxt, None, **self.lk)
            fb = np.linalg.norm(back - self.pts, axis=1)
            inside = (nxt[:, 0] >= 0) & (nxt[:, 0] < w - 1) & (nxt[:, 1] >= 0)
            inside &= nxt[:, 1] < h - 1
            ok = (st[:, 0] == 1) & (st2[:, 0] == 1) & (fb < p.fb_error_px) & inside
            prev_u, self.pts, self.ids = self.pts[ok], nxt[ok], self.ids[ok]
            if len(self.pts) >= 8:
                _, mask = cv2.findFundamentalMat(
                    self._undistort(prev_u),
                    self._undistort(self.pts),
                    cv2.FM_RANSAC,
                    p.ransac_px,
                    0.999,
                )
                if mask is not None:
                    keep = mask[:, 0] == 1
                    self.pts, self.ids = self.pts[keep], self.ids[keep]
        need = p.max_features - len(self.pts)
        if need > 0:
            mask = np.full((h, w), 255, np.uint8)
            for u, v in self.pts:
                cv2.circle(mask, (int(u), int(v)), int(p.min_distance_px), 0, -1)
            new = cv2.goodFeaturesToTrack(
                img, need, p.quality_level, p.min_distance_px, mask=mask, blockSize=5
            )
            if new is not None:
                new = new.reshape(-1, 2).astype(np.float32)
                self.pts = np.vstack([self.pts, new])
                self.ids = np.concatenate(
                    [self.ids, np.arange(self.next_id, self.next_id + len(new))]
                )
                self.next_id += len(new)
        self.prev = img
        return self.ids.copy(), self._undistort(self.pts)


# --------------------------------------------------------------------------- back end


def _kx(k: int) -> int:
    return gtsam.symbol("x", k)


def _kv(k: int) -> int:
    return gtsam.symbol("v", k)


def _kb(k: int) -> int:
    return gtsam.symbol("b", k)


def _imu_params(seq: EurocSequence, p: VioParams) -> gtsam.PreintegrationCombinedParams:
    ip = gtsam.PreintegrationCombinedParams.MakeSharedU(GRAVITY_MPS2)
    s2 = p.imu_noise_scale**2
    eye = np.eye(3)
    ip.setAccelerometerCovariance(eye * seq.accel_noise_density**2 * s2)
    ip.setGyroscopeCovariance(eye * seq.gyro_noise_density**2 * s2)
    ip.setBiasAccCovariance(eye * seq.accel_random_walk**2 * s2)
    ip.setBiasOmegaCovariance(eye * seq.gyro_random_walk**2 * s2)
    ip.setIntegrationCovariance(eye * 1e-8)  # position integration error [m^2 s]
    return ip


def _integrate(pim, seq: EurocSequence, t0: int, t1: int) -> None:
    """Add the IMU samples covering [t0, t1) ns to ``pim`` (each held until the next one)."""
    t = seq.imu_t_ns
    i0 = max(int(np.searchsorted(t, t0, side="right")) - 1, 0)
    i1 = int(np.searchsorted(t, t1, side="left"))
    for i in range(i0, i1):
        a = max(t[i], t0)
        b = min(t[i + 1], t1) if i + 1 < len(t) else t1
        if b > a:
            pim.integrateMeasurement(seq.accel_mps2[i], seq.gyro_radps[i], (b - a) * 1e-9)


def _unroll(
    uv: np.ndarray,
    seq: EurocSequence,
    t_ns: int,
    p: VioParams,
    K: np.ndarray,
    gyro_bias: np.ndarray,
) -> np.ndarray:
    """Undistorted pixels ``uv`` of a rolling-shutter image stamped ``t_ns`` moved to where
    the camera at ``t_ns`` sees each (first order: the rotation between a row's time, offset
    ``(v / (h - 1) - 0.5) readout_s``, and the stamp, integrated from the gyro; the
    translation in that time, millimetres, is left)."""
    if p.readout_s <= 0.0 or len(uv) == 0:
        return uv
    h = seq.resolution[1]
    dt = (uv[:, 1] / (h - 1) - 0.5) * p.readout_s  # [s]
    half = 0.5 * p.readout_s
    t, gyro = seq.imu_t_ns, seq.gyro_radps - gyro_bias
    sel = np.nonzero((t >= t_ns - 1e9 * half) & (t <= t_ns + 1e9 * half))[0]
    r_cb = seq.T_imu_cam[:3, :3].T
    if len(sel) == 0:
        w = r_cb @ gyro[min(int(np.searchsorted(t, t_ns)), len(t) - 1)]
        angles = np.outer(dt, w)
    else:  # the camera's rotation vector from the stamp to each row (trapezoids)
        tau = (t[sel] - t_ns) * 1e-9
        w = gyro[sel] @ r_cb.T
        cum = np.vstack(
            [np.zeros(3), np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(tau)[:, None], axis=0)]
        )
        angles = np.column_stack(
            [np.interp(dt, tau, cum[:, k]) - np.interp(0.0, tau, cum[:, k]) for k in range(3)]
        )
    rays = np.linalg.solve(K, np.column_stack([uv, np.ones(len(uv))]).T).T
    moved = np.einsum("nij,nj->ni", _rotations(angles), rays)
    out = (K @ moved.T).T
    return out[:, :2] / out[:, 2:3]


def _rotations(rotvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of rotation vectors (n, 3) [rad] (Rodrigues)."""
    theta = np.linalg.norm(rotvecs, axis=1)
    k = rotvecs / np.where(theta > 1e-12, theta, 1.0)[:, None]
    kx = np.zeros((len(k), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx -= kx.transpose(0, 2, 1)
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3) + s * kx + (1 - c) * kx @ kx


def _initial_state(seq: EurocSequence, p: VioParams, t0: int) -> gtsam.NavState:
    if p.init == "groundtruth":
        if seq.gt_t_ns is None:
            raise ValueError(
                f"{seq.root / 'state_groundtruth_estimate0' / 'data.csv'}: file missing, "
                "needed by init='groundtruth'"
            )
        j = int(np.argmin(np.abs(seq.gt_t_ns - t0)))
        qw, qx, qy, qz = seq.gt_quat_wxyz[j]
        pose = gtsam.Pose3(gtsam.Rot3.Quaternion(qw, qx, qy, qz), seq.gt_positions_m[j])
        return gtsam.NavState(pose, seq.gt_velocities_mps[j])
    if p.init != "imu":
        raise ValueError(f"VioParams.init must be 'imu' or 'groundtruth', not {p.init!r}")
    sel = (seq.imu_t_ns >= t0) & (seq.imu_t_ns <= t0 + int(p.init_s * 1e9))
    f = seq.accel_mps2[sel].mean(axis=0) if sel.any() else seq.accel_mps2[0]
    roll = np.arctan2(f[1], f[2])
    pitch = np.arctan2(-f[0], np.hypot(f[1], f[2]))
    return gtsam.NavState(gtsam.Pose3(gtsam.Rot3.Ypr(0.0, pitch, roll), np.zeros(3)), np.zeros(3))


def _quat_xyzw(rot: gtsam.Rot3) -> np.ndarray:
    q = rot.toQuaternion()
    return np.array([q.x(), q.y(), q.z(), q.w()])


class _Recorder:
    def __init__(self) -> None:
        self.t: list[int] = []
        self.pos: list[np.ndarray] = []
        self.quat: list[np.ndarray] = []
        self.ms: list[float] = []

    def add(self, t_ns: int, pose: gtsam.Pose3, started: float) -> None:
        """Record the pose at ``t_ns`` [ns] and the time since ``started`` (perf_counter [s])."""
        self.t.append(int(t_ns))
        self.pos.append(np.asarray(pose.translation(), float))
        self.quat.append(_quat_xyzw(pose.rotation()))
        self.ms.append((time.perf_counter() - started) * 1e3)

    def result(self, lost_t: int | None, frames: int) -> VioResult:
        """The recorded run of ``frames`` camera frames, lost at ``lost_t`` [ns] (None: not)."""
        n = len(self.t)
        return VioResult(
            t_ns=np.asarray(self.t, np.int64),
            positions_m=np.asarray(self.pos, float).reshape(n, 3),
            quat_xyzw=np.asarray(self.quat, float).reshape(n, 4),
            ms_per_frame=np.asarray(self.ms, float),
            lost=lost_t is not None,
            lost_t_ns=lost_t,
            frames=frames,
        )


def _as_sequence(seq_or_path: EurocSequence | str | Path) -> EurocSequence:
    return seq_or_path if isinstance(seq_or_path, EurocSequence) else load_euroc(seq_or_path)


def _first_frame(seq: EurocSequence, p: VioParams) -> int:
    """Index of the first camera frame with IMU data (and, for init="groundtruth", ground
    truth) at or before it."""
    t0 = seq.imu_t_ns[0]
    if p.init == "groundtruth" and seq.gt_t_ns is not None:
        t0 = max(t0, seq.gt_t_ns[0])
    return int(np.searchsorted(seq.cam_t_ns, t0, side="left"))


def _read_image(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError(f"{path}: image missing or unreadable")
    return img


def _prior_factors(nav: gtsam.NavState, p: VioParams) -> list:
    """Priors on the first keyframe: yaw and position fixed (gauge), roll/pitch, v, b loose."""
    rp, tiny = p.init_sigma_rp_rad, 1e-3
    pose_sig = np.array([rp, rp, tiny, tiny, tiny, tiny])  # Pose3 tangent: rot then trans
    bias_sig = np.r_[np.full(3, p.init_sigma_ba_mps2), np.full(3, p.init_sigma_bg_radps)]
    return [
        gtsam.PriorFactorPose3(_kx(0), nav.pose(), gtsam.noiseModel.Diagonal.Sigmas(pose_sig)),
        gtsam.PriorFactorVector(
            _kv(0), nav.velocity(), gtsam.noiseModel.Isotropic.Sigma(3, p.init_sigma_v_mps)
        ),
        gtsam.PriorFactorConstantBias(
            _kb(0), gtsam.imuBias.ConstantBias(), gtsam.noiseModel.Diagonal.Sigmas(bias_sig)
        ),
    ]


def run_vio(seq_or_path: EurocSequence | str | Path, params: VioParams | None = None) -> VioResult:
    """Run the VIO on a sequence (or its ``mav0`` path); see the module docstring.

    Never raises on a bad flight (``lost`` says so); raises ValueError on malformed input.
    """
    p = params or VioParams()
    seq = _as_sequence(seq_or_path)
    rec = _Recorder()
    first = _first_frame(seq, p)
    n_frames = len(seq.cam_t_ns)
    if first >= n_frames:
        return rec.result(None, n_frames)
    fx, fy, cx, cy = seq.intrinsics
    K = gtsam.Cal3_S2(fx, fy, 0.0, cx, cy)
    body_P_cam = gtsam.Pose3(seq.T_imu_cam)
    pix_noise = gtsam.noiseModel.Isotropic.Sigma(2, p.pixel_sigma)
    sp = gtsam.SmartProjectionParams()
    sp.setDegeneracyMode(gtsam.DegeneracyMode.ZERO_ON_DEGENERACY)
    sp.setLinearizationMode(gtsam.LinearizationMode.HESSIAN)
    sp.setLandmarkDistanceThreshold(p.landmark_max_m)
    sp.setDynamicOutlierRejectionThreshold(p.outlier_px)
    imu_p = _imu_params(seq, p)
    lm_p = gtsam.LevenbergMarquardtParams()
    lm_p.setMaxIterations(p.lm_iterations)
    lm_p.setRelativeErrorTol(1e-4)

    tracker = _Tracker(p, seq)
    nav = _initial_state(seq, p, int(seq.cam_t_ns[first]))
    bias = gtsam.imuBias.ConstantBias()
    values = gtsam.Values()
    values.insert(_kx(0), nav.pose())
    values.insert(_kv(0), nav.velocity())
    values.insert(_kb(0), bias)
    priors: list = _prior_factors(nav, p)
    window = [0]  # keyframe indices in the window, oldest first
    imu_factors: dict[int, gtsam.CombinedImuFactor] = {}  # keyed by the later keyframe
    # track id -> [(pose key, undistorted uv [px])] of the window keyframes since its reset
    tracks: dict[int, list[tuple[int, np.ndarray]]] = {}
    pim = gtsam.PreintegratedCombinedMeasurements(imu_p, bias)

    def smart(obs: list[tuple[int, np.ndarray]]) -> gtsam.SmartProjectionPoseFactorCal3_S2:
        fac = gtsam.SmartProjectionPoseFactorCal3_S2(pix_noise, K, body_P_cam, sp)
        for key, uv in obs:
            fac.add(uv, key)
        return fac

    def graph() -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for f in priors:
            g.add(f)
        for k in window[1:]:
            g.add(imu_factors[k])
        for obs in tracks.values():
            if len(obs) >= p.min_track_obs:
                g.add(smart(obs))
        return g

    def marginalise() -> None:
        nonlocal priors
        k0, k1 = window[0], window[1]
        old = {tid for tid, obs in tracks.items() if obs and obs[0][0] == _kx(k0)}
        g = gtsam.NonlinearFactorGraph()
        for f in priors:
            g.add(f)
        g.add(imu_factors.pop(k1))
        for tid in old:
            if len(tracks[tid]) >= p.min_track_obs:
                g.add(smart(tracks[tid]))
        _, rest = g.linearize(values).eliminatePartialSequential(
            gtsam.Ordering([_kx(k0), _kv(k0), _kb(k0)])
        )
        priors = [gtsam.LinearContainerFactor(rest.at(i), values) for i in range(rest.size())]
        for tid in old:
            tracks[tid] = []  # restarts at the next keyframe: no observation counted twice
        for key in (_kx(k0), _kv(k0), _kb(k0)):
            values.erase(key)
        window.pop(0)

    lost_t: int | None = None
    pim_t = int(seq.cam_t_ns[first])  # pim holds the IMU from the last keyframe to here [ns]
    for fi in range(first, n_frames):
        started = time.perf_counter()
        t_ns = int(seq.cam_t_ns[fi])
        ids, uv = tracker.step(_read_image(seq.cam_files[fi]))
        bg = values.atConstantBias(_kb(window[-1])).gyroscope()
        uv = _unroll(uv, seq, t_ns, p, tracker.K, np.asarray(bg))
        if fi == first:
            rec.add(t_ns, nav.pose(), started)
            for tid, z in zip(ids, uv):
                tracks[int(tid)] = [(_kx(0), z)]
            continue
        if len(ids) < p.min_tracks:
            lost_t = t_ns
            break
        _integrate(pim, seq, pim_t, t_ns)
        pim_t = t_ns
        kl = window[-1]
        pred = pim.predict(
            gtsam.NavState(values.atPose3(_kx(kl)), values.atVector(_kv(kl))),
            values.atConstantBias(_kb(kl)),
        )
        if (fi - first) % p.keyframe_every:
            rec.add(t_ns, pred.pose(), started)
            continue
        k = kl + 1
        window.append(k)
        values.insert(_kx(k), pred.pose())
        values.insert(_kv(k), pred.velocity())
        values.insert(_kb(k), values.atConstantBias(_kb(kl)))
        imu_factors[k] = gtsam.CombinedImuFactor(
            _kx(kl), _kv(kl), _kx(k), _kv(k), _kb(kl), _kb(k), pim
        )
        key = _kx(k)
        for tid, z in zip(ids, uv):
            tracks.setdefault(int(tid), []).append((key, z))
        for tid in [t for t, obs in tracks.items() if not obs]:  # reset and no longer seen
            del tracks[tid]
        try:
            est = gtsam.LevenbergMarquardtOptimizer(graph(), values, lm_p).optimize()
            pose, vel = est.atPose3(_kx(k)), est.atVector(_kv(k))
            ok = bool(np.all(np.isfinite(pose.matrix())) and np.all(np.isfinite(vel)))
            ok = ok and float(np.linalg.norm(vel)) <= p.max_speed_mps
            if ok:
                values.update(est)
                if len(window) > p.window:
                    marginalise()
        except (RuntimeError, ValueError):  # gtsam's IndeterminantLinearSystem and kin
            ok = False
        if not ok:
            lost_t = t_ns
            break
        rec.add(t_ns, pose, started)
        pim = gtsam.PreintegratedCombinedMeasurements(imu_p, values.atConstantBias(_kb(k)))
    return rec.result(lost_t, n_frames)


def dead_reckoning(
    seq_or_path: EurocSequence | str | Path, params: VioParams | None = None
) -> VioResult:
    """IMU-only propagation from the same initial state and zero biases (no vision).

    The reference that shows what the camera adds; ``ms_per_frame`` is the propagation cost.
    """
    p = params or VioParams()
    seq = _as_sequence(seq_or_path)
    rec = _Recorder()
    first = _first_frame(seq, p)
    if first >= len(seq.cam_t_ns):
        return rec.result(None, len(seq.cam_t_ns))
    t0 = int(seq.cam_t_ns[first])
    nav = _initial_state(seq, p, t0)
    pim = gtsam.PreintegratedCombinedMeasurements(_imu_params(seq, p), gtsam.imuBias.ConstantBias())
    pim_t = t0
    for t_ns in seq.cam_t_ns[first:]:
        started = time.perf_counter()
        _integrate(pim, seq, pim_t, int(t_ns))
        pim_t = int(t_ns)
        rec.add(int(t_ns), pim.predict(nav, gtsam.imuBias.ConstantBias()).pose(), started)
    return rec.result(None, len(seq.cam_t_ns))
