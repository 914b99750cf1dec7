"""The GTSAM VIO baseline (fwavsim.studies.odometry.vio) on a synthetic EuRoC-layout sequence."""

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gtsam")
cv2 = pytest.importorskip("cv2")
pytest.importorskip("evo")

from evo.core import metrics, sync  # noqa: E402
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402

from fwavsim.io.euroc import EurocSequence, load_euroc  # noqa: E402
from fwavsim.studies.odometry import vio  # noqa: E402

from .euroc_synthetic import synthetic_euroc  # noqa: E402

DURATION_S = 8.0


def ate_rmse_m(result: vio.VioResult, seq: EurocSequence) -> float:
    """Translation ATE RMSE [m] after SE(3) alignment to the ground truth (evo)."""
    est = PoseTrajectory3D(
        result.positions_m, result.quat_xyzw[:, [3, 0, 1, 2]], result.t_ns * 1e-9
    )
    ref = PoseTrajectory3D(seq.gt_positions_m, seq.gt_quat_wxyz, seq.gt_t_ns * 1e-9)
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.003)
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(metrics.StatisticsType.rmse))


@pytest.fixture(scope="module")
def mav0(tmp_path_factory) -> Path:
    return synthetic_euroc(tmp_path_factory.mktemp("euroc"), seed=0, duration_s=DURATION_S)


@pytest.fixture(scope="module")
def seq(mav0) -> EurocSequence:
    return load_euroc(mav0)


@pytest.fixture(scope="module")
def result(seq) -> vio.VioResult:
    return vio.run_vio(seq)


def test_loads_the_synthetic_layout(seq):
    assert len(seq.cam_t_ns) == len(seq.cam_files) == 161
    assert seq.imu_t_ns.dtype == np.int64 and seq.imu_t_ns[0] == 1_700_000_000_000_000_000
    # At rest the specific force is +g along the body's up axis.
    assert np.allclose(seq.accel_mps2[:50].mean(axis=0), [0, 0, 9.81], atol=0.1)
    assert seq.T_imu_cam[:3, 2] == pytest.approx([1.0, 0.0, 0.0])  # looks forward


def test_vio_tracks_the_synthetic_sequence(seq, result):
    assert not result.lost and result.lost_t_ns is None
    assert result.frames == len(result.t_ns) == len(seq.cam_t_ns)
    assert np.array_equal(result.t_ns, seq.cam_t_ns)
    assert np.allclose(np.linalg.norm(result.quat_xyzw, axis=1), 1.0)
    assert np.all(result.ms_per_frame > 0)
    # Measured 1.4 cm on this 8 s flight of ~1 m extent (1.3 cm at 10 s, 1.6 cm for seed 1).
    assert ate_rmse_m(result, seq) < 0.06


def test_vision_beats_imu_only_propagation(seq, result):
    dr = vio.dead_reckoning(seq)
    assert not dr.lost and len(dr.t_ns) == len(seq.cam_t_ns)
    # Measured 0.24 m for the IMU alone (biases uncorrected) against the VIO's 1.4 cm.
    assert ate_rmse_m(dr, seq) > max(0.12, 5 * ate_rmse_m(result, seq))


def test_groundtruth_init_starts_on_the_ground_truth(seq):
    short = dataclasses.replace(seq, cam_t_ns=seq.cam_t_ns[:5], cam_files=seq.cam_files[:5])
    res = vio.run_vio(short, vio.VioParams(init="groundtruth"))
    assert res.positions_m[0] == pytest.approx(seq.gt_positions_m[0])
    assert not res.lost and len(res.t_ns) == 5


def test_lost_when_the_images_go_blank(seq, tmp_path):
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((240, 320), 128, np.uint8))
    cut = 30
    files = seq.cam_files[:cut] + [blank] * 10
    dark = dataclasses.replace(seq, cam_t_ns=seq.cam_t_ns[: cut + 10], cam_files=files)
    res = vio.run_vio(dark)
    assert res.lost and res.lost_t_ns == int(seq.cam_t_ns[cut])
    assert len(res.t_ns) == cut and res.frames == cut + 10
    assert np.all(np.isfinite(res.positions_m))


def test_write_tum(result, tmp_path):
    """The package's one TUM writer, on the VIO's estimate: nanoseconds exact near 1.7e9 s
    (a float64 of seconds would not keep them), one ``#`` header line."""
    from fwavsim.io.export import write_tum

    path = write_tum(tmp_path / "est.tum", result.t_ns, result.positions_m, result.quat_xyzw)
    header, *rows = path.read_text().splitlines()
    assert header == "# timestamp tx ty tz qx qy qz qw"
    assert len(rows) == len(result.t_ns)
    first = rows[0].split()
    assert first[0] == "1700000000.000000000" and len(first) == 8
    stamps = [row.split()[0].split(".") for row in rows]
    assert [int(s) * 10**9 + int(ns) for s, ns in stamps] == [int(t) for t in result.t_ns]
    assert np.allclose(np.loadtxt(path)[:, 4:], result.quat_xyzw, atol=1e-6)
    with pytest.raises(ValueError, match="timestamps for"):
        write_tum(tmp_path / "bad.tum", result.t_ns[:-1], result.positions_m, result.quat_xyzw)


@pytest.fixture
def csv_only(mav0, tmp_path) -> Path:
    """A copy of the sequence's text files, with an empty image folder."""
    dst = tmp_path / "mav0"
    for src in mav0.rglob("*"):
        if src.suffix in (".csv", ".yaml"):
            (dst / src.relative_to(mav0)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, dst / src.relative_to(mav0))
    (dst / "cam0" / "data").mkdir()
    return dst


def _drop_header(path: Path) -> None:
    path.write_text("\n".join(path.read_text().splitlines()[1:]))


def _swap_rows(path: Path) -> None:
    lines = path.read_text().splitlines()
    lines[5], lines[6] = lines[6], lines[5]
    path.write_text("\n".join(lines))


@pytest.mark.parametrize(
    ("target", "damage"),
    [
        ("cam0/data.csv", Path.unlink),
        ("cam0/data.csv", _drop_header),
        ("imu0/data.csv", _swap_rows),
        ("cam0/sensor.yaml", lambda p: p.write_text("camera_model: pinhole\n")),
    ],
)
def test_malformed_input_names_the_file(csv_only, target, damage):
    assert load_euroc(csv_only).gt_t_ns is not None
    damage(csv_only / target)
    with pytest.raises(ValueError, match=str(csv_only / target)):
        load_euroc(csv_only)


def test_missing_image_names_the_file(csv_only):
    with pytest.raises(ValueError, match=r"\.png"):
        vio.run_vio(csv_only)


def test_the_rolling_shutter_compensation_rotates_each_row_to_the_stamp():
    """A camera yawing at a constant rate (about its own y axis) reading out over 10 ms: a
    feature on the middle row stays, one on the top row (5 ms before the stamp) moves by
    fx w dt, one on the bottom row by the opposite; a global shutter moves nothing."""
    w_y = 2.0  # [rad/s] about the camera's y axis (body = camera here)
    t = np.arange(0, 200_000_000, 1_000_000, dtype=np.int64)  # 1 kHz for 0.2 s [ns]
    fx = 266.0
    seq = EurocSequence(
        root=Path("."),
        imu_t_ns=t,
        gyro_radps=np.tile([0.0, w_y, 0.0], (len(t), 1)),
        accel_mps2=np.tile([0.0, 0.0, 9.81], (len(t), 1)),
        gyro_noise_density=1e-4,
        gyro_random_walk=1e-5,
        accel_noise_density=1e-3,
        accel_random_walk=1e-4,
        cam_t_ns=np.array([100_000_000]),
        cam_files=[Path("x.png")],
        intrinsics=(fx, fx, 159.5, 119.5),
        distortion=np.zeros(4),
        resolution=(320, 240),
        T_imu_cam=np.eye(4),
    )
    K = np.array([[fx, 0, 159.5], [0, fx, 119.5], [0, 0, 1.0]])
    uv = np.array([[159.5, 119.5], [159.5, 0.0], [159.5, 239.0]])
    p = vio.VioParams(readout_s=0.01)
    out = vio._unroll(uv, seq, 100_000_000, p, K, np.zeros(3))
    np.testing.assert_allclose(out[0], uv[0], atol=1e-9)
    assert out[1, 0] - uv[1, 0] == pytest.approx(fx * w_y * -0.005, rel=1e-3)
    assert out[2, 0] - uv[2, 0] == pytest.approx(fx * w_y * 0.005, rel=1e-3)
    assert np.array_equal(vio._unroll(uv, seq, 100_000_000, vio.VioParams(), K, np.zeros(3)), uv)
