"""The odometry study's ground truth and metrics (with ``evo``).

Ground truth: a sensor frame's pose at any time, from the episode's state stream (the
fuselage pose at the logged rate: position interpolated linearly, attitude by slerp)
times the sensor's mount (:func:`fwavsim.io.export.sensor_mounts`).

Metrics of an estimate against the ground truth at the estimate's own times:

* ``ate_m``: the RMS of the position error after the least-squares SE(3) alignment
  (Umeyama, ``evo``'s ``align``) of the whole estimate to the truth; ``ate_sim3_m`` the
  same after a Sim(3) alignment (scale too: for monocular estimates);
* ``drift_m_s``: the RMS over every 1 s window of the translation error of the relative
  motion over that window (``evo``'s RPE, all pairs of poses 1 s apart): metres of error
  per second of flight; ``rot_drift_deg_s`` the same for the rotation angle;
* ``ms``: the mean wall time per scan or frame [ms];
* ``failed``: the pipeline raised or lost tracking, its poses are not finite, it
  estimated under FAIL_COVERAGE of the frames, or its ATE exceeds FAIL_ATE_M: then
  ``ate_m``, ``drift_m_s`` and ``rot_drift_deg_s`` are left out (None), so that the
  means are over the runs that tracked and the failures are counted beside them;
  ``ate_any_m`` keeps the ATE of every run that gave poses.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fwavsim.io.reader import Episode

FAIL_ATE_M = 1.0  # an estimate this far off (after alignment) has lost track
FAIL_COVERAGE = 0.9  # fewer estimated frames than this fraction: lost
DRIFT_WINDOW_S = 1.0


def body_poses(ep: Episode, t_us: np.ndarray) -> np.ndarray:
    """The fuselage's pose (4 x 4, world) at each time [us] (clipped to the logged span)."""
    s = ep.table("state")
    ts = s["t_us"].astype(float)
    t = np.clip(np.asarray(t_us, dtype=float), ts[0], ts[-1])
    rot = Slerp(ts, Rotation.from_quat(np.column_stack([s["qx"], s["qy"], s["qz"], s["qw"]])))
    out = np.tile(np.eye(4), (len(t), 1, 1))
    out[:, :3, :3] = rot(t).as_matrix()
    out[:, :3, 3] = np.column_stack([np.interp(t, ts, s[c]) for c in ("px", "py", "pz")])
    return out


def sensor_poses(ep: Episode, t_us: np.ndarray, mount: np.ndarray) -> np.ndarray:
    """The pose (4 x 4, world) at each time [us] of the frame at ``mount`` (4 x 4, in the
    fuselage frame)."""
    return body_poses(ep, t_us) @ mount


def _trajectory(poses: np.ndarray, t_s: np.ndarray):
    from evo.core.trajectory import PoseTrajectory3D

    return PoseTrajectory3D(poses_se3=list(poses), timestamps=np.asarray(t_s, dtype=float))


def score(
    estimate: np.ndarray,
    truth: np.ndarray,
    t_us: np.ndarray,
    *,
    frames: int,
    ms: np.ndarray,
    lost: bool = False,
    scale: bool = False,
) -> dict:
    """The metrics (module docstring) of the poses ``estimate`` against ``truth`` (each
    (n, 4, 4), at the times ``t_us``), where the sequence had ``frames`` frames and each
    estimate took ``ms`` [ms]; ``lost``: the pipeline raised or reported lost tracking;
    ``scale``: also the Sim(3)-aligned ATE."""
    from evo.core import metrics

    out = {
        "ate_m": None,
        "ate_any_m": None,
        "drift_m_s": None,
        "rot_drift_deg_s": None,
        "ms": float(np.mean(ms)) if len(ms) else None,
        "failed": True,
    }
    if scale:
        out["ate_sim3_m"] = None
    n = len(t_us)
    if n < 3 or not np.all(np.isfinite(estimate)):
        return out
    t_s = np.asarray(t_us, dtype=float) / 1e6
    ref, est = _trajectory(truth, t_s), _trajectory(estimate, t_s)
    aligned = _trajectory(estimate, t_s)
    aligned.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, aligned))
    ate = float(ape.get_statistic(metrics.StatisticsType.rmse))
    out["ate_any_m"] = ate
    if scale:
        est.align(ref, correct_scale=True)
        ape.process_data((ref, est))
        out["ate_sim3_m"] = float(ape.get_statistic(metrics.StatisticsType.rmse))
    failed = lost or n < FAIL_COVERAGE * frames or not math.isfinite(ate) or ate > FAIL_ATE_M
    out["failed"] = bool(failed)
    if failed:
        if scale:
            out["ate_sim3_m"] = None
        return out
    out["ate_m"] = ate
    dt = float(np.median(np.diff(t_s)))
    step = max(1, round(DRIFT_WINDOW_S / dt))
    if n > step:  # relative motions are the same for the estimate however it is aligned
        for key, relation in (
            ("drift_m_s", metrics.PoseRelation.translation_part),
            ("rot_drift_deg_s", metrics.PoseRelation.rotation_angle_deg),
        ):
            rpe = metrics.RPE(relation, delta=step, delta_unit=metrics.Unit.frames, all_pairs=True)
            rpe.process_data((ref, aligned))
            out[key] = float(rpe.get_statistic(metrics.StatisticsType.rmse)) / (step * dt)
    return out
