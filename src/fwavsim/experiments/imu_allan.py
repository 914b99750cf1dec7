"""Allan deviation of a recorded IMU stream (``fwavsim imu allan FILE``): the overlapping
Allan deviation of each measured axis (``allantools``), the white-noise density and bias
random walk fitted to it (:func:`fwavsim.sensors.allan.fit_allan`), a log-log plot with
the fits and the -1/2 and +1/2 slopes, and the figures as JSON."""

from __future__ import annotations

from pathlib import Path

import allantools
import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt
import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from fwavsim._json import dumps as strict_json
from fwavsim.sensors.allan import fit_allan

AXES = ("ax", "ay", "az", "gx", "gy", "gz")
UNITS = {"a": ("m/s^2", "m/s^2/sqrt(Hz)", "m/s^3/sqrt(Hz)"),
         "g": ("rad/s", "rad/s/sqrt(Hz)", "rad/s^2/sqrt(Hz)")}  # fmt: skip


def read_imu(path: Path) -> dict[str, np.ndarray]:
    """The columns of an ``imu.csv`` or ``imu.parquet`` file."""
    table = pq.read_table(path) if path.suffix == ".parquet" else pacsv.read_csv(path)
    return {name: table.column(name).to_numpy() for name in table.column_names}


def allan_report(path: Path, out_dir: Path) -> dict:
    """Fit every measured axis of the IMU file ``path``; write ``allan.png`` and
    ``allan.json`` into ``out_dir``; return the JSON content."""
    cols = read_imu(path)
    missing = [c for c in ("t_us", *AXES) if c not in cols]
    if missing:
        raise ValueError(f"{path}: not an IMU stream, missing columns {missing}")
    t_us = cols["t_us"].astype(np.int64)
    steps = np.diff(t_us)
    if len(t_us) < 100 or np.any(steps != steps[0]):
        raise ValueError(f"{path}: need >= 100 evenly spaced samples")
    rate = 1e6 / steps[0]
    record_s = len(t_us) / rate
    out_dir.mkdir(parents=True, exist_ok=True)
    fig, panels = plt.subplots(1, 2, figsize=(12, 5))
    report = {"file": str(path), "rate_hz": rate, "record_s": record_s, "axes": {}}
    for axis in AXES:
        taus, adev, _, _ = allantools.oadev(cols[axis].astype(float), rate=rate,
                                            data_type="freq", taus="octave")  # fmt: skip
        fit = fit_allan(taus, adev, record_s)
        unit, nd_unit, rw_unit = UNITS[axis[0]]
        report["axes"][axis] = {
            "noise_density": fit.noise_density, "noise_density_unit": nd_unit,
            "random_walk": fit.random_walk, "random_walk_unit": rw_unit,
        }  # fmt: skip
        ax = panels[0 if axis[0] == "a" else 1]
        (line,) = ax.loglog(taus, adev, "o", ms=3, label=axis)
        ax.loglog(taus, fit.adev(taus), "-", color=line.get_color(), lw=0.8)
        ax.set(xlabel="tau [s]", ylabel=f"Allan deviation [{unit}]")
    for ax, kind in zip(panels, ("accelerometer", "gyroscope")):
        ax.set_title(f"{kind}: points measured, lines fitted (N/sqrt(tau), K sqrt(tau/3))")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(f"{path.name}: {record_s:.0f} s at {rate:g} Hz")
    fig.tight_layout()
    fig.savefig(out_dir / "allan.png", dpi=120)
    plt.close(fig)
    (out_dir / "allan.json").write_text(strict_json(report, indent=2))
    return report
