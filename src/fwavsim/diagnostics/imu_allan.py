"""Allan deviation of a recorded IMU stream (``fwavsim imu allan FILE``): the overlapping
Allan deviation of each measured axis (``allantools``), the white-noise density and bias
random walk fitted to it (:func:`fwavsim.sensors.allan.fit_allan`), a log-log plot with
the fits and the -1/2 and +1/2 slopes, and the figures as JSON.

The fit describes the sensor only if the record is static: each axis a constant plus
sensor noise. :func:`static_check` decides that from the data, per axis, with two tests
that a moving or flapping vehicle fails by a wide margin (a static record passes within
a few tens of per cent): the variance within 1 s windows against the white-noise variance
from successive differences (smooth motion inflates the first only), and the measured
Allan deviation against the fitted white-noise + random-walk curve (a wingbeat's
vibration puts a bump on it at a quarter to half its period, which no fit follows)."""

from __future__ import annotations

import math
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
# Static-record limits (see the module docstring): window / white-noise variance within
# [1/2, 2], measured / fitted Allan deviation within a factor 2.5 at every tau fitted.
# Static records measured: 0.86-1.12 and <= 1.4 (100 samples to 6 h, three IMU presets);
# a hovering episode's IMU at 50-1000 Hz: up to 23 and 16-114 on its moving axes.
MAX_VARIANCE_RATIO = 2.0
MAX_FIT_DEVIATION = 2.5
UNITS = {
    "a": ("m/s^2", "m/s^2/sqrt(Hz)", "m/s^3/sqrt(Hz)"),
    "g": ("rad/s", "rad/s/sqrt(Hz)", "rad/s^2/sqrt(Hz)"),
}


def read_imu(path: Path) -> dict[str, np.ndarray]:
    """The columns of an ``imu.csv`` or ``imu.parquet`` file."""
    table = pq.read_table(path) if path.suffix == ".parquet" else pacsv.read_csv(path)
    return {name: table.column(name).to_numpy() for name in table.column_names}


def variance_ratio(x: np.ndarray, rate_hz: float) -> float:
    """Mean variance of ``x`` in 1 s windows (at least 10 samples, at most a tenth of the
    record) over the white-noise variance from successive differences: ~1 for a constant
    plus white noise (random walk and bias instability add little within 1 s), far
    above 1 when the signal moves within a window."""
    n = len(x)
    w = max(10, min(round(rate_hz), n // 10))
    within = float(x[: n // w * w].reshape(-1, w).var(axis=1, ddof=1).mean())
    white = float(np.mean(np.diff(x) ** 2) / 2.0)
    if white <= 0.0:  # a noise-free axis: static if also constant
        return 1.0 if within <= 0.0 else math.inf
    return within / white


def static_check(axes: dict[str, dict]) -> tuple[bool, list[str]]:
    """Whether the record is static (see the module docstring), from each axis's
    ``variance_ratio`` and ``fit_deviation``; and the axes that move."""
    moving = [
        axis
        for axis, a in axes.items()
        if not 1.0 / MAX_VARIANCE_RATIO <= a["variance_ratio"] <= MAX_VARIANCE_RATIO
        or not a["fit_deviation"] <= MAX_FIT_DEVIATION
    ]
    return not moving, moving


def allan_report(path: Path, out_dir: Path) -> dict:
    """Fit every measured axis of the IMU file ``path``; write ``allan.png`` and
    ``allan.json`` into ``out_dir``; return the JSON content. Its ``static`` is False,
    with a ``warning``, when the record is not static (:func:`static_check`): then the
    fits describe the motion, not the sensor."""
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
        taus, adev, _, _ = allantools.oadev(
            cols[axis].astype(float), rate=rate, data_type="freq", taus="octave"
        )
        fit = fit_allan(taus, adev, record_s)
        unit, nd_unit, rw_unit = UNITS[axis[0]]
        fitted = taus <= record_s / 10.0  # as fit_allan
        with np.errstate(divide="ignore", invalid="ignore"):
            log_dev = np.abs(np.log(adev[fitted] / fit.adev(taus[fitted])))
        report["axes"][axis] = {
            "noise_density": fit.noise_density,
            "noise_density_unit": nd_unit,
            "random_walk": fit.random_walk,
            "random_walk_unit": rw_unit,
            "variance_ratio": variance_ratio(cols[axis].astype(float), rate),
            "fit_deviation": float(np.exp(np.max(log_dev))) if log_dev.size else math.nan,
        }
        ax = panels[0 if axis[0] == "a" else 1]
        (line,) = ax.loglog(taus, adev, "o", ms=3, label=axis)
        ax.loglog(taus, fit.adev(taus), "-", color=line.get_color(), lw=0.8)
        ax.set(xlabel="tau [s]", ylabel=f"Allan deviation [{unit}]")
    for ax, kind in zip(panels, ("accelerometer", "gyroscope")):
        ax.set_title(f"{kind}: points measured, lines fitted (N/sqrt(tau), K sqrt(tau/3))")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    static, moving = static_check(report["axes"])
    report["static"] = static
    if not static:
        report["warning"] = (
            f"not a static record ({', '.join(moving)} vary beyond sensor noise): the "
            "fitted noise density and random walk describe the motion, not the sensor"
        )
    fig.suptitle(
        f"{path.name}: {record_s:.1f} s at {rate:g} Hz"
        + ("" if static else " - NOT STATIC: the fits describe the motion")
    )
    fig.tight_layout()
    fig.savefig(out_dir / "allan.png", dpi=120)
    plt.close(fig)
    (out_dir / "allan.json").write_text(strict_json(report, indent=2))
    return report
