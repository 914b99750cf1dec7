"""The EuRoC/ASL ``mav0`` layout (visual-inertial pipelines: VINS-Fusion, OpenVINS, our
VIO): :func:`export_euroc` writes an episode's IMU, camera and ground truth in it, and
:func:`load_euroc` reads such a folder back (ours or a real EuRoC sequence) into an
:class:`EurocSequence`.

The layout: ``mav0/imu0`` (``data.csv``: ``t_ns, w[rad/s], a[m/s^2]``, specific force in the
IMU frame; ``sensor.yaml``: noise densities), ``mav0/cam0`` (``data.csv`` of PNG names,
``sensor.yaml``: pinhole intrinsics, radial-tangential distortion, ``T_BS`` camera-to-body)
and ``mav0/state_groundtruth_estimate0`` (optional for the reader). The body frame B is the
IMU frame. Malformed input raises :class:`ValueError` naming the file.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from fwavsim.io.export import sensor_mounts
from fwavsim.io.reader import Episode

try:
    import yaml
except ImportError:  # pragma: no cover - PyYAML ships with the project's environment
    yaml = None

# The data.csv header lines EuRoC's sequences have.
IMU_CSV_HEADER = (
    "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
    "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\n"
)
CAM_CSV_HEADER = "#timestamp [ns],filename\n"
_IMU_COLS = 7  # t, gyro xyz, accel xyz
_GT_MIN_COLS = 11  # t, p xyz, q wxyz, v xyz (biases optional)


@dataclass
class EurocSequence:
    """An EuRoC/ASL ``mav0`` folder in memory (SI units, times in ns)."""

    root: Path
    imu_t_ns: np.ndarray  # (m,) int64
    gyro_radps: np.ndarray  # (m, 3)
    accel_mps2: np.ndarray  # (m, 3) specific force
    gyro_noise_density: float  # [rad/s/sqrt(Hz)]
    gyro_random_walk: float  # [rad/s^2/sqrt(Hz)]
    accel_noise_density: float  # [m/s^2/sqrt(Hz)]
    accel_random_walk: float  # [m/s^3/sqrt(Hz)]
    cam_t_ns: np.ndarray  # (n,) int64
    cam_files: list[Path]
    intrinsics: tuple[float, float, float, float]  # fx, fy, cx, cy [px]
    distortion: np.ndarray  # (4,) k1, k2, p1, p2
    resolution: tuple[int, int]  # width, height [px]
    T_imu_cam: np.ndarray  # (4, 4) camera pose in the IMU (body) frame
    gt_t_ns: np.ndarray | None = None  # (k,) int64
    gt_positions_m: np.ndarray | None = None  # (k, 3)
    gt_quat_wxyz: np.ndarray | None = None  # (k, 4)
    gt_velocities_mps: np.ndarray | None = None  # (k, 3)


# --------------------------------------------------------------------------- reader


def _read_csv(path: Path, cols: int) -> tuple[np.ndarray, list[list[str]]]:
    """Integer ns timestamps and the string fields of an EuRoC csv; checks header and order."""
    if not path.is_file():
        raise ValueError(f"{path}: file missing")
    lines = [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    if not lines or not lines[0].startswith("#"):
        raise ValueError(f"{path}: expected a header line starting with '#'")
    rows = [[f.strip() for f in ln.split(",")] for ln in lines[1:]]
    if not rows:
        raise ValueError(f"{path}: no data rows")
    try:
        if any(len(r) < cols for r in rows):
            raise ValueError("short row")
        t = np.array([int(r[0]) for r in rows], dtype=np.int64)
    except ValueError as err:
        raise ValueError(f"{path}: malformed row ({err}); expected {cols} fields") from None
    if np.any(np.diff(t) <= 0):
        raise ValueError(f"{path}: timestamps not strictly increasing")
    return t, rows


def _floats(path: Path, rows: list[list[str]], cols: slice) -> np.ndarray:
    try:
        return np.array([[float(f) for f in r[cols]] for r in rows])
    except ValueError as err:
        raise ValueError(f"{path}: non-numeric field ({err})") from None


def _read_yaml(path: Path) -> dict:
    """A sensor.yaml as a dict (PyYAML, or a regex reader of the keys used here)."""
    if not path.is_file():
        raise ValueError(f"{path}: file missing")
    text = "\n".join(ln for ln in path.read_text().splitlines() if not ln.startswith("%"))
    if yaml is not None:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as err:
            raise ValueError(f"{path}: not valid YAML ({err})") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: expected a mapping")
        return data
    data: dict = {}
    for key, val in re.findall(r"^(\w+):[ \t]*(\[[^\]]*\]|[^\n#]*)", text, re.MULTILINE):
        val = val.strip()
        if val.startswith("["):
            data[key] = [_scalar(v) for v in val[1:-1].split(",") if v.strip()]
        elif val:
            data[key] = _scalar(val)
    m = re.search(r"^T_BS:.*?data:\s*\[([^\]]*)\]", text, re.MULTILINE | re.DOTALL)
    if m:
        data["T_BS"] = {"data": [float(v) for v in m.group(1).split(",")]}
    return data


def _scalar(s: str) -> float | str:
    s = s.strip()
    try:
        return float(s)
    except ValueError:
        return s


def _yaml_get(path: Path, data: dict, key: str, length: int | None = None):
    if key not in data:
        raise ValueError(f"{path}: missing key '{key}'")
    val = data[key]
    if key == "T_BS":
        try:
            mat = np.asarray(val["data"], dtype=float)
        except (TypeError, KeyError, ValueError):
            raise ValueError(f"{path}: T_BS needs a 16-element 'data' list") from None
        if mat.size != 16:
            raise ValueError(f"{path}: T_BS needs a 16-element 'data' list")
        return mat.reshape(4, 4)
    if length is not None:
        try:
            arr = np.asarray(val, dtype=float)
        except (TypeError, ValueError):
            arr = np.zeros(0)
        if arr.shape != (length,):
            raise ValueError(f"{path}: '{key}' needs {length} numbers")
        return arr
    try:
        return float(val)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: '{key}' is not a number") from None


def load_euroc(mav0: str | Path) -> EurocSequence:
    """Read an EuRoC/ASL ``mav0`` folder (images stay on disk); ValueError if malformed."""
    root = Path(mav0)
    if not root.is_dir():
        raise ValueError(f"{root}: not a directory")
    imu_csv = root / "imu0" / "data.csv"
    imu_t, imu_rows = _read_csv(imu_csv, _IMU_COLS)
    imu = _floats(imu_csv, imu_rows, slice(1, 7))
    imu_yaml = root / "imu0" / "sensor.yaml"
    iy = _read_yaml(imu_yaml)
    cam_csv = root / "cam0" / "data.csv"
    cam_t, cam_rows = _read_csv(cam_csv, 2)
    cam_dir = root / "cam0" / "data"
    if not cam_dir.is_dir():
        raise ValueError(f"{cam_dir}: image directory missing")
    cam_yaml = root / "cam0" / "sensor.yaml"
    cy = _read_yaml(cam_yaml)
    if str(cy.get("camera_model", "pinhole")) != "pinhole":
        raise ValueError(f"{cam_yaml}: only camera_model 'pinhole' is supported")
    dist_model = str(cy.get("distortion_model", "radial-tangential"))
    if dist_model not in ("radial-tangential", "radtan"):
        raise ValueError(f"{cam_yaml}: only distortion_model 'radial-tangential' is supported")
    fx, fy, cx, cyy = _yaml_get(cam_yaml, cy, "intrinsics", 4)
    res = _yaml_get(cam_yaml, cy, "resolution", 2)
    seq = EurocSequence(
        root=root,
        imu_t_ns=imu_t,
        gyro_radps=imu[:, :3],
        accel_mps2=imu[:, 3:],
        gyro_noise_density=_yaml_get(imu_yaml, iy, "gyroscope_noise_density"),
        gyro_random_walk=_yaml_get(imu_yaml, iy, "gyroscope_random_walk"),
        accel_noise_density=_yaml_get(imu_yaml, iy, "accelerometer_noise_density"),
        accel_random_walk=_yaml_get(imu_yaml, iy, "accelerometer_random_walk"),
        cam_t_ns=cam_t,
        cam_files=[cam_dir / r[1] for r in cam_rows],
        intrinsics=(fx, fy, cx, cyy),
        distortion=_yaml_get(cam_yaml, cy, "distortion_coefficients", 4),
        resolution=(int(res[0]), int(res[1])),
        T_imu_cam=np.linalg.inv(_yaml_get(imu_yaml, iy, "T_BS")) @ _yaml_get(cam_yaml, cy, "T_BS"),
    )
    gt_csv = root / "state_groundtruth_estimate0" / "data.csv"
    if gt_csv.is_file():
        gt_t, gt_rows = _read_csv(gt_csv, _GT_MIN_COLS)
        gt = _floats(gt_csv, gt_rows, slice(1, 11))
        seq.gt_t_ns, seq.gt_positions_m = gt_t, gt[:, :3]
        seq.gt_quat_wxyz, seq.gt_velocities_mps = gt[:, 3:7], gt[:, 7:10]
    return seq


# --------------------------------------------------------------------------- writer


def _yaml_matrix(m: np.ndarray) -> str:
    rows = ",\n         ".join(", ".join(f"{v:.9f}" for v in row) for row in m)
    return f"  cols: 4\n  rows: 4\n  data: [{rows}]"


def _kalibr_noise(meta: dict) -> dict[str, float]:
    """The IMU's continuous-time noise densities and random walks under EuRoC's names
    (meta.json's ``imu_noise``; for an episode written before it, resolved from the
    config as the simulator does)."""
    if meta.get("imu_noise") is not None:
        return meta["imu_noise"]["kalibr"]
    from fwavsim.config.schema import ImuConfig
    from fwavsim.sensors.imu import imu_noise_summary

    return imu_noise_summary(ImuConfig.model_validate(meta["config"]["sensors"]["imu"]))["kalibr"]


def export_euroc(episode: Episode, out_dir: str | Path) -> Path:
    """Write the IMU, camera and ground truth of ``episode`` in the EuRoC/ASL layout
    (``mav0/imu0``, ``mav0/cam0``, ``mav0/state_groundtruth_estimate0``, each with
    ``data.csv`` and ``sensor.yaml``; nanosecond timestamps; the body frame B is the IMU
    frame; the IMU's noise densities and random walks in ``imu0/sensor.yaml`` as EuRoC
    gives them; camera images 8-bit grayscale as in EuRoC, stamped at mid-exposure).
    Returns the ``mav0`` directory."""
    rows = episode.meta.get("rows", {})
    if "imu" not in rows:
        raise ValueError(f"{episode.path}: no IMU stream (EuRoC needs imu0)")
    sensors = episode.meta["config"]["sensors"]
    imu_cfg = sensors["imu"]
    mounts = sensor_mounts(episode.meta)
    t_fi = mounts["imu"]  # IMU in the fuselage frame
    imu_pos = t_fi[:3, 3]
    mav = Path(out_dir) / "mav0"
    imu_dir = mav / "imu0"
    imu_dir.mkdir(parents=True, exist_ok=True)
    imu = episode.table("imu")
    ns = imu["t_us"].astype(np.int64) * 1000
    cols = ["gx", "gy", "gz", "ax", "ay", "az"]
    with (imu_dir / "data.csv").open("w") as fh:
        fh.write(IMU_CSV_HEADER)
        for i in range(len(ns)):
            fh.write(f"{ns[i]}," + ",".join(f"{imu[c][i]:.9g}" for c in cols) + "\n")
    rate = 1e9 / np.median(np.diff(ns)) if len(ns) > 1 else imu_cfg["rate_hz"]
    noise = "".join(f"{k}: {v:.6e}\n" for k, v in _kalibr_noise(episode.meta).items())
    (imu_dir / "sensor.yaml").write_text(
        f"sensor_type: imu\ncomment: fwavsim IMU, preset {imu_cfg['preset']}\nT_BS:\n"
        f"{_yaml_matrix(np.eye(4))}\nrate_hz: {rate:g}\n{noise}"
    )
    gt_dir = mav / "state_groundtruth_estimate0"
    gt_dir.mkdir(parents=True, exist_ok=True)
    with (gt_dir / "data.csv").open("w") as fh:
        fh.write(
            "#timestamp,p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],"
            "q_RS_y [],q_RS_z [],v_RS_R_x [m s^-1],v_RS_R_y [m s^-1],v_RS_R_z [m s^-1],"
            "b_w_RS_S_x [rad s^-1],b_w_RS_S_y [rad s^-1],b_w_RS_S_z [rad s^-1],"
            "b_a_RS_S_x [m s^-2],b_a_RS_S_y [m s^-2],b_a_RS_S_z [m s^-2]\n"
        )
        for i in range(len(ns)):  # the IMU frame's pose: fuselage pose x mount
            r = Rotation.from_quat([imu["qx"][i], imu["qy"][i], imu["qz"][i], imu["qw"][i]])
            p = np.array([imu["px"][i], imu["py"][i], imu["pz"][i]]) + r.apply(imu_pos)
            q = (r * Rotation.from_matrix(t_fi[:3, :3])).as_quat()  # x, y, z, w
            w_body = np.array([imu["wx"][i], imu["wy"][i], imu["wz"][i]])
            v = np.array([imu["vx"][i], imu["vy"][i], imu["vz"][i]]) + r.apply(
                np.cross(w_body, imu_pos)
            )
            bias = [imu[f"bias_{c}"][i] for c in cols]
            vals = [*p, q[3], q[0], q[1], q[2], *v, *bias]
            fh.write(f"{ns[i]}," + ",".join(f"{x:.9g}" for x in vals) + "\n")
    (gt_dir / "sensor.yaml").write_text(
        "sensor_type: visual-inertial\ncomment: fwavsim ground truth of the IMU frame\n"
        f"T_BS:\n{_yaml_matrix(np.eye(4))}\n"
    )
    if "camera" in rows:
        cam = sensors["camera"]
        info = json.loads((episode.path / "camera" / "camera_info.json").read_text())
        t_bs = np.linalg.inv(t_fi) @ mounts["camera_optical"]
        cam_dir = mav / "cam0"
        (cam_dir / "data").mkdir(parents=True, exist_ok=True)
        index = episode.table("camera")
        with (cam_dir / "data.csv").open("w") as fh:
            fh.write(CAM_CSV_HEADER)
            # Stamped at the frame's mid-exposure (of its middle band): the time of its
            # pose, which is what a VIO takes an image's stamp for (the frame's start,
            # t_us, is up to readout / 2 + exposure / 2 earlier, degrees of wingbeat
            # rocking).
            for i, t_us in enumerate(index["t_mid_us"]):
                stamp = int(t_us) * 1000
                gray = np.array(Image.fromarray(episode.frame(i)["rgb"]).convert("L"))
                Image.fromarray(gray).save(cam_dir / "data" / f"{stamp}.png")
                fh.write(f"{stamp},{stamp}.png\n")
        k = np.array(info["K"])
        (cam_dir / "sensor.yaml").write_text(
            f"sensor_type: camera\ncomment: fwavsim camera, preset {cam['preset']}\nT_BS:\n"
            f"{_yaml_matrix(t_bs)}\nrate_hz: {info['rate_hz']:g}\n"
            f"resolution: [{info['width']}, {info['height']}]\ncamera_model: pinhole\n"
            f"intrinsics: [{k[0, 0]:.6f}, {k[1, 1]:.6f}, {k[0, 2]:.6f}, {k[1, 2]:.6f}]\n"
            "distortion_model: radial-tangential\ndistortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n"
        )
    return mav
