"""A static report of one episode (:func:`write_report`): PNG figures and one self-contained
``report.html`` (the figures embedded as base64 PNG; no script, no network access).

Sections: the run (termination, duration, seed, index, drawn parameters, versions); the
trajectory against the controller's reference and the position error; the aerodynamic
force over a few wingbeats against the wingbeat phase and the wingbeat means against the
weight; the wind at the vehicle; for each sensor stream its configured and its measured
rate. The same episode gives byte-identical files (the report adds no time stamp, path or
matplotlib version).
"""

from __future__ import annotations

import base64
import html
import io
import itertools
import json
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon, Rectangle
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from fwavsim.control.reference import HoverReference, WaypointReference
from fwavsim.io import Episode, open_episode
from fwavsim.io.png import PNG_METADATA
from fwavsim.world.scene import Part, Scene, SceneObject

FORMATS = ("html", "png")
DPI = 110
NOT_SENSORS = ("state", "cycles", "control")  # the streams of the simulation itself
WINGBEATS_SHOWN = 4  # representative wingbeats in the phase plot
PHASE_TICKS = (
    (0.0, "0"),
    (math.pi / 2, "π/2"),
    (math.pi, "π"),
    (1.5 * math.pi, "3π/2"),
    (2 * math.pi, "2π"),
)


def write_report(
    episode_path: str | Path, out_dir: str | Path, *, formats: tuple[str, ...] = FORMATS
) -> dict:
    """Write the report of the episode at ``episode_path`` into ``out_dir``.

    ``formats``: ``"png"`` writes the figures as ``out_dir/*.png``; ``"html"`` writes
    ``out_dir/report.html`` with the same PNG bytes embedded. Returns ``html`` (its path or
    None), ``png`` ({figure name: path}, empty without ``"png"``) and the key numbers:
    ``position_error_rms_m`` and ``position_error_max_m`` [m] (the Euclidean distance of
    the logged position from the reference at each state row), ``wind_mean_m_s`` and
    ``wind_std_m_s`` (per axis, world frame) and ``wind_speed_mean_m_s`` and
    ``wind_speed_std_m_s`` [m/s] at the body, ``cycle_force_z_mean_n`` (mean of the
    wingbeat means of ``aero_force_z`` [N], NaN without wingbeats), ``weight_n`` [N] (None
    without a trim) and ``sensor_rates`` ({stream: :func:`stream_rate`}).
    """
    formats = tuple(formats)
    unknown = sorted(set(formats) - set(FORMATS))
    if unknown:
        raise ValueError(f"unknown report formats {unknown}; choose from {list(FORMATS)}")
    ep = open_episode(episode_path)
    meta, cfg = ep.meta, ep.meta["config"]
    state = ep.table("state")
    t_s = state["t_us"] / 1e6
    position = np.column_stack([state[c] for c in ("px", "py", "pz")])
    reference = reference_positions(cfg["reference"], t_s)
    error = np.linalg.norm(position - reference, axis=1)
    wind = np.column_stack([state[f"wind_body_{a}"] for a in "xyz"])
    speed = np.linalg.norm(wind, axis=1)
    cycles = ep.table("cycles") if "cycles" in ep.streams else {}
    trim = meta.get("trim") or {}
    weight = trim.get("weight_n")
    rates = {
        name: stream_rate(ep.table(name)["t_us"], cfg.get("sensors", {}).get(name))
        for name in ep.streams
        if name not in NOT_SENSORS
    }
    cycle_fz = cycles.get("aero_force_z", np.zeros(0))
    result: dict = {
        "position_error_rms_m": _rms(error),
        "position_error_max_m": float(error.max()) if error.size else math.nan,
        "wind_mean_m_s": _mean(wind).tolist(),
        "wind_std_m_s": _std(wind).tolist(),
        "wind_speed_mean_m_s": float(_mean(speed)),
        "wind_speed_std_m_s": float(_std(speed)),
        "cycle_force_z_mean_n": float(_mean(cycle_fz)),
        "weight_n": weight,
        "sensor_rates": rates,
    }

    scene = ep.path / "scene.json"
    figures = {"trajectory": _trajectory_figure(t_s, position, reference, error, cfg)}
    if scene.is_file():
        figures["scene"] = _scene_figure(json.loads(scene.read_text()), position, reference)
    figures["wingbeats"] = _wingbeat_figure(state, weight)
    figures["cycles"] = _cycles_figure(cycles, weight)
    figures["wind"] = _wind_figure(t_s, wind, speed)
    if rates:
        stamps = {n: ep.table(n)["t_us"] for n in rates}
        end_s = meta["ticks"] * meta["dt_s"]
        figures["sensor_rates"] = _rates_figure(stamps, rates, end_s)
    pngs = {name: _png_bytes(fig) for name, fig in figures.items()}

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result["png"] = {}
    if "png" in formats:
        for name, data in pngs.items():
            path = out_dir / f"{name}.png"
            path.write_bytes(data)
            result["png"][name] = path
    result["html"] = None
    if "html" in formats:
        path = out_dir / "report.html"
        path.write_text(_html(ep, result, pngs, cycles), encoding="utf-8")
        result["html"] = path
    return result


def reference_positions(reference: dict, t_s: np.ndarray) -> np.ndarray:
    """The reference position [m] (n, 3) at times ``t_s`` [s] of the ``reference`` section
    of a resolved config (meta.json ``config.reference``), sampled from the controller's
    own reference (:mod:`fwavsim.control.reference`)."""
    if reference["type"] == "waypoints":
        ref = WaypointReference(
            [
                (w["t_s"], np.asarray(w["position_m"], float), math.radians(w["yaw_deg"]))
                for w in reference["waypoints"]
            ]
        )
    else:
        ref = HoverReference(reference["position_m"], math.radians(reference["yaw_deg"]))
    return np.array([ref.sample(float(t)).position for t in t_s]).reshape(-1, 3)


def stream_rate(t_us: np.ndarray, sensor_cfg: dict | None) -> dict:
    """Configured and measured rate of one stream from its time stamps ``t_us`` [us]:
    ``configured_hz`` (``rate_hz`` of ``sensor_cfg``, None if not configured),
    ``measured_hz`` (1e6 / the median interval, None below two samples), ``count``,
    ``first_s`` [s] and the ``median``/``min``/``max_interval_us`` [us]."""
    t_us = np.asarray(t_us, dtype=np.int64)
    gaps = np.diff(t_us)
    median = float(np.median(gaps)) if gaps.size else None
    return {
        "configured_hz": None if sensor_cfg is None else sensor_cfg.get("rate_hz"),
        "measured_hz": 1e6 / median if median else None,
        "count": int(t_us.size),
        "first_s": float(t_us[0]) / 1e6 if t_us.size else None,
        "median_interval_us": median,
        "min_interval_us": int(gaps.min()) if gaps.size else None,
        "max_interval_us": int(gaps.max()) if gaps.size else None,
    }


# --- numbers ---------------------------------------------------------------------------


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


def _mean(x: np.ndarray) -> np.ndarray:
    return x.mean(axis=0) if len(x) else np.full(x.shape[1:], math.nan)


def _std(x: np.ndarray) -> np.ndarray:
    return x.std(axis=0) if len(x) else np.full(x.shape[1:], math.nan)


def _wingbeats(phase: np.ndarray) -> list[slice]:
    """Row ranges of the complete wingbeats: from one phase wrap to the next (the first
    starts at row 0 if the episode starts at phase 0, as the simulator's reset does)."""
    starts = np.flatnonzero(np.diff(phase) < 0) + 1
    if len(phase) and phase[0] == 0.0:
        starts = np.concatenate([[0], starts])
    return [slice(a, b) for a, b in itertools.pairwise(starts)]


# --- figures ---------------------------------------------------------------------------


def _png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata=PNG_METADATA)
    return buf.getvalue()


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)
    ax.set_axis_off()


def _trajectory_figure(t_s, position, reference, error, cfg: dict) -> Figure:
    """Top view, height over time and position error over time, against the reference."""
    fig = Figure(figsize=(13, 4.2), layout="constrained")
    top, height, err = fig.subplots(1, 3, width_ratios=(1.0, 1.3, 1.3))
    if not len(t_s):
        for ax in (top, height, err):
            _no_data(ax, "no state rows")
        return fig
    top.plot(reference[:, 0], reference[:, 1], "k--", lw=1.2, label="reference")
    top.plot(position[:, 0], position[:, 1], lw=1.0, color="C0", label="flown")
    top.plot(*position[0, :2], "o", color="C0", ms=5, label="start")
    top.plot(*position[-1, :2], "s", color="C0", ms=5, label="end")
    ref = cfg["reference"]
    if ref["type"] == "waypoints":
        wp = np.array([w["position_m"] for w in ref["waypoints"]])
        top.plot(wp[:, 0], wp[:, 1], "kx", ms=7, label="waypoints")
    else:
        top.plot(*ref["position_m"][:2], "k+", ms=10, mew=1.5, label="hover point")
    # Hover wanders by centimetres: at least a 10 cm window, equal scales.
    both = np.vstack([position[:, :2], reference[:, :2]])
    centre = (both.min(axis=0) + both.max(axis=0)) / 2
    half = max(0.05, 0.55 * float((both.max(axis=0) - both.min(axis=0)).max()))
    top.set(
        xlim=(centre[0] - half, centre[0] + half),
        ylim=(centre[1] - half, centre[1] + half),
        aspect="equal",
        xlabel="x [m]",
        ylabel="y [m]",
        title="top view (world)",
    )
    top.legend(fontsize=7, loc="best")

    height.plot(t_s, reference[:, 2], "k--", lw=1.2, label="reference")
    height.plot(t_s, position[:, 2], lw=1.0, label="flown")
    height.set(xlabel="t [s]", ylabel="z [m]", title="height")
    height.legend(fontsize=8)

    for i, axis in enumerate("xyz"):
        err.plot(t_s, position[:, i] - reference[:, i], lw=0.7, label=f"{axis} - {axis}_ref")
    err.plot(t_s, error, "k", lw=1.2, label="|p - p_ref|")
    err.axhline(
        _rms(error),
        color="C3",
        ls=":",
        lw=1.0,
        label=f"RMS {_rms(error) * 100:.2f} cm, max {error.max() * 100:.2f} cm",
    )
    err.set(xlabel="t [s]", ylabel="error [m]", title="position error")
    err.legend(fontsize=7)
    return fig


def _footprint(obj: SceneObject, part: Part):
    """The part's outline seen from above, in the world [m]: a circle for a sphere or an
    upright cylinder or capsule, else the outline of its (enclosing) box."""
    yaw = Rotation.from_euler("z", obj.yaw)
    rot = yaw * Rotation.from_matrix(part.rotation())
    centre = np.array(obj.position) + yaw.apply(part.pos)
    upright = abs(part.euler[0]) < 1e-9 and abs(part.euler[1]) < 1e-9
    if part.kind == "sphere" or (part.kind != "box" and upright):
        return Circle(tuple(centre[:2]), part.size[0])
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    xy = rot.apply(corners * part.half_size())[:, :2] + centre[:2]
    return Polygon(xy[ConvexHull(xy).vertices])


def _scene_figure(scene: dict, position, reference) -> Figure:
    """The scene from above (object outlines in their class colours; moving objects at
    their initial pose, dashed) with the flight path."""
    fig = Figure(figsize=(7.5, 6), layout="constrained")
    ax = fig.subplots()
    lo, hi = scene["bounds_m"]
    ax.add_patch(
        Rectangle(lo[:2], hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="0.4", lw=0.8, ls=":")
    )
    colours = {c["id"]: c["rgb"] for c in scene["classes"]}
    seen = set()
    for obj in Scene.from_record(scene).objects:
        for part in obj.parts:
            bottom = obj.position[2] + part.local_extent()[0][2]
            if bottom >= hi[2] - 1e-9:  # a ceiling would hide the rest
                continue
            patch = _footprint(obj, part)
            label = obj.class_name if obj.class_name not in seen else None
            seen.add(obj.class_name)
            patch.set(
                fc=colours.get(obj.class_id, (0.5, 0.5, 0.5)),
                alpha=0.6,
                ec="0.2",
                lw=0.5,
                ls="--" if obj.path is not None else "-",
                label=label,
            )
            ax.add_patch(patch)
    if len(position):
        ax.plot(reference[:, 0], reference[:, 1], "k--", lw=1.0, label="reference")
        ax.plot(position[:, 0], position[:, 1], color="C3", lw=1.5, label="flown")
        ax.plot(*position[0, :2], "o", color="C3", ms=5)
    ax.set(
        xlim=(lo[0] - 0.3, hi[0] + 0.3),
        ylim=(lo[1] - 0.3, hi[1] + 0.3),
        aspect="equal",
        xlabel="x [m]",
        ylabel="y [m]",
        title=f"scene ({scene['kind']}, {len(scene['objects'])} objects) from above; "
        "dashed: moving, at start",
    )
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def _phase_axis(ax) -> None:
    ax.set_xticks([p for p, _ in PHASE_TICKS], [label for _, label in PHASE_TICKS])
    ax.set_xlim(0.0, 2 * math.pi)
    ax.set_xlabel("wingbeat phase [rad]")


def _wingbeat_figure(state: dict, weight: float | None) -> Figure:
    """``aero_force_z`` and each wing's signed lift over representative wingbeats against
    the wingbeat phase."""
    fig = Figure(figsize=(12, 4.2), layout="constrained")
    force, lift = fig.subplots(1, 2, sharex=True)
    beats = _wingbeats(state["wingbeat_phase"])
    if not beats:
        for ax in (force, lift):
            _no_data(ax, "no complete wingbeat in the state rows")
        return fig
    picks = np.unique(np.linspace(0, len(beats) - 1, min(len(beats), WINGBEATS_SHOWN)).round())
    for colour, k in enumerate(picks.astype(int)):
        rows = beats[k]
        phase = state["wingbeat_phase"][rows]
        label = f"wingbeat {k + 1} (t = {state['t_us'][rows.start] / 1e6:.3f} s)"
        force.plot(phase, state["aero_force_z"][rows], color=f"C{colour}", lw=1.0, label=label)
        lift.plot(phase, state["signed_lift_l"][rows], color=f"C{colour}", lw=1.0, label=label)
        lift.plot(phase, state["signed_lift_r"][rows], color=f"C{colour}", lw=1.0, ls="--")
    if weight is not None:
        force.axhline(weight, color="k", ls=":", lw=1.0, label=f"weight {weight * 1e3:.1f} mN")
        lift.axhline(weight / 2, color="k", ls=":", lw=1.0, label="weight / 2")
    force.set(ylabel="aero_force_z [N]", title="total aerodynamic force, world z")
    lift.set(
        ylabel="signed lift [N]", title="each wing's lift along body z (solid: left, dashed: right)"
    )
    for ax in (force, lift):
        _phase_axis(ax)
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.legend(fontsize=7)
    return fig


def _cycles_figure(cycles: dict, weight: float | None) -> Figure:
    """Wingbeat means of the vertical force and the signed lifts over the episode."""
    fig = Figure(figsize=(9, 4), layout="constrained")
    ax = fig.subplots()
    if not len(cycles.get("t_us", ())):
        _no_data(ax, "no complete wingbeat (cycles stream empty or absent)")
        return fig
    mid = (cycles["t_us"] + cycles["t_end_us"]) / 2e6
    ax.plot(mid, cycles["aero_force_z"], "o-", ms=3, lw=1.0, label="aero_force_z")
    ax.plot(
        mid,
        cycles["signed_lift_l"] + cycles["signed_lift_r"],
        "s-",
        ms=3,
        lw=1.0,
        label="signed_lift_l + signed_lift_r",
    )
    ax.plot(mid, cycles["signed_lift_l"], lw=0.8, label="signed_lift_l")
    ax.plot(mid, cycles["signed_lift_r"], lw=0.8, ls="--", label="signed_lift_r")
    if weight is not None:
        ax.axhline(weight, color="k", ls=":", lw=1.0, label=f"weight {weight * 1e3:.1f} mN")
    ax.set(
        xlabel="t (wingbeat middle) [s]",
        ylabel="wingbeat mean [N]",
        title=f"wingbeat means ({len(mid)} wingbeats)",
    )
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return fig


def _wind_figure(t_s, wind, speed) -> Figure:
    """Wind at the body's centre of mass: components and magnitude, with mean and std."""
    fig = Figure(figsize=(12, 4), layout="constrained")
    comp, mag = fig.subplots(1, 2, sharex=True)
    if not len(t_s):
        for ax in (comp, mag):
            _no_data(ax, "no state rows")
        return fig
    for i, axis in enumerate("xyz"):
        mean, std = wind[:, i].mean(), wind[:, i].std()
        comp.plot(
            t_s,
            wind[:, i],
            color=f"C{i}",
            lw=0.8,
            label=f"wind_body_{axis}: mean {mean:+.3f}, std {std:.3f} m/s",
        )
        comp.axhline(mean, color=f"C{i}", ls=":", lw=0.8)
    mag.plot(
        t_s, speed, "k", lw=0.8, label=f"|wind|: mean {speed.mean():.3f}, std {speed.std():.3f} m/s"
    )
    mag.axhspan(
        speed.mean() - speed.std(), speed.mean() + speed.std(), color="0.85", label="mean ± std"
    )
    mag.axhline(speed.mean(), color="k", ls=":", lw=0.8)
    comp.set(xlabel="t [s]", ylabel="wind [m/s]", title="wind at the body CoM (world frame)")
    mag.set(xlabel="t [s]", ylabel="speed [m/s]", title="wind speed at the body CoM")
    comp.legend(fontsize=7)
    mag.legend(fontsize=7)
    return fig


def _rates_figure(stamps: dict[str, np.ndarray], rates: dict[str, dict], end_s: float) -> Figure:
    """Interval between consecutive samples of each stream against its configured period,
    over the episode's time ``[0, end_s]`` [s]."""
    fig = Figure(figsize=(4.2 * len(stamps) + 0.6, 3.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(stamps)))
    for ax, (name, t_us) in zip(axes, stamps.items()):
        r = rates[name]
        if r["configured_hz"]:
            ax.axhline(
                1e3 / r["configured_hz"],
                color="k",
                ls="--",
                lw=1.0,
                label=f"configured {r['configured_hz']:g} Hz",
            )
        if t_us.size > 1:
            ax.plot(
                t_us[1:] / 1e6,
                np.diff(t_us) / 1e3,
                "o",
                ms=3,
                color="C0",
                label=f"measured {r['measured_hz']:g} Hz (median)",
            )
        else:
            ax.text(
                0.5, 0.5, f"{t_us.size} sample(s): no interval", ha="center", transform=ax.transAxes
            )
        ax.set(
            xlim=(0.0, end_s),
            xlabel="t [s]",
            ylabel="interval [ms]",
            title=f"{name} ({t_us.size} samples)",
        )
        ax.legend(fontsize=7)
    return fig


# --- HTML ------------------------------------------------------------------------------

CSS = """body{font-family:sans-serif;max-width:1400px;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:.5em 0 1em}td,th{border:1px solid #bbb;padding:2px 8px;
text-align:left;font-size:90%}th{background:#eee}td.n{text-align:right;font-family:monospace}
img{max-width:100%;display:block;margin:.5em 0}h2{border-bottom:1px solid #ccc}"""


def _fmt(value) -> str:
    """A value for a table cell: floats to 6 significant digits, lists element-wise."""
    if value is None:
        return "-"
    if isinstance(value, bool | str | int):
        return str(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return ", ".join(f"{k}: {_fmt(v)}" for k, v in value.items())
    return str(value)


def _table(rows: list[tuple], header: tuple | None = None) -> str:
    out = ["<table>"]
    if header:
        out.append("<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in header) + "</tr>")
    for row in rows:
        cells = [
            f"<th>{html.escape(str(row[0]))}</th>"
            if header is None
            else f"<td>{html.escape(str(row[0]))}</td>"
        ]
        for v in row[1:]:
            num = isinstance(v, int | float) and not isinstance(v, bool)
            cells.append(f"<td{' class=n' if num else ''}>{html.escape(_fmt(v))}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _img(name: str, data: bytes, alt: str) -> str:
    src = "data:image/png;base64," + base64.b64encode(data).decode("ascii")
    return f'<img id="fig-{name}" alt="{html.escape(alt)}" src="{src}">'


def _html(ep: Episode, result: dict, pngs: dict[str, bytes], cycles: dict) -> str:
    meta, cfg = ep.meta, ep.meta["config"]
    term = meta.get("termination", {})
    stats = meta.get("stats", {})
    title = f"{cfg.get('name', '')} / {ep.path.name}"
    run = [
        ("termination", term.get("reason")),
        ("message", term.get("message")),
        ("duration [s]", term.get("t_us", 0) / 1e6),
        ("configured duration [s]", cfg.get("duration_s")),
        ("seed", meta.get("seed")),
        ("episode index", meta.get("episode_index")),
        ("vehicle", cfg.get("vehicle", {}).get("name")),
        ("reference", cfg["reference"]["type"]),
        ("wind", cfg.get("wind", {}).get("type")),
        ("scene", cfg.get("scene", {}).get("type")),
        ("physics step dt [s]", meta.get("dt_s")),
        ("ticks", meta.get("ticks")),
        ("wind sampling", meta.get("wind_sampling")),
        ("rows", meta.get("rows")),
    ]
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>fwavsim report: {html.escape(title)}</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>fwavsim episode report: {html.escape(title)}</h1>",
        "<h2 id=run>Run</h2>",
        _table(run),
        "<h3>Drawn parameters</h3>",
        _table(list(meta.get("parameters", {}).items())),
        "<h3>Versions</h3>",
        _table(list(meta.get("versions", {}).items())),
    ]

    n = len(ep.table("state")["t_us"])
    errors = [
        ("position error RMS [m]", result["position_error_rms_m"], f"{n} state rows"),
        ("position error max [m]", result["position_error_max_m"], f"{n} state rows"),
        ("meta.json stats RMS [m]", stats.get("position_error_rms_m"), "controller ticks"),
        ("meta.json stats max [m]", stats.get("position_error_max_m"), "controller ticks"),
        ("final position [m]", stats.get("final_position_m"), ""),
        ("final speed [m/s]", stats.get("final_speed_m_s"), ""),
    ]
    parts += [
        "<h2 id=trajectory>Trajectory against the reference</h2>",
        _table(errors),
        "<p>The reference is the controller's (minimum-jerk segments between waypoints, or "
        "the hover point) at each state row's time; the error is |p - p_ref|.</p>",
        _img("trajectory", pngs["trajectory"], "trajectory and position error"),
    ]
    if "scene" in pngs:
        parts.append(_img("scene", pngs["scene"], "scene from above"))

    weight, fz = result["weight_n"], result["cycle_force_z_mean_n"]
    forces = [
        ("wingbeats (cycles rows)", len(cycles.get("t_us", ()))),
        ("wingbeat frequency [Hz], mean", float(_mean(cycles.get("frequency_hz", np.zeros(0))))),
        ("aero_force_z, mean of wingbeat means [N]", fz),
        ("weight [N] (trim)", weight),
        ("mean aero_force_z / weight", fz / weight if weight else None),
    ]
    parts += [
        "<h2 id=forces>Forces over wingbeats</h2>",
        _table(forces),
        _img("wingbeats", pngs["wingbeats"], "forces against the wingbeat phase"),
        _img("cycles", pngs["cycles"], "wingbeat means against the weight"),
    ]

    mean, std = result["wind_mean_m_s"], result["wind_std_m_s"]
    wind = [(f"wind_body_{a}", mean[i], std[i]) for i, a in enumerate("xyz")]
    wind.append(("|wind|", result["wind_speed_mean_m_s"], result["wind_speed_std_m_s"]))
    parts += [
        "<h2 id=wind>Wind at the vehicle</h2>",
        _table(wind, header=("component", "mean [m/s]", "std [m/s]")),
        _img("wind", pngs["wind"], "wind at the body"),
    ]

    if result["sensor_rates"]:
        header = (
            "stream",
            "configured [Hz]",
            "measured [Hz]",
            "samples",
            "first [s]",
            "median interval [us]",
            "min interval [us]",
            "max interval [us]",
        )
        rows = [
            (
                name,
                r["configured_hz"],
                r["measured_hz"],
                r["count"],
                r["first_s"],
                r["median_interval_us"],
                r["min_interval_us"],
                r["max_interval_us"],
            )
            for name, r in result["sensor_rates"].items()
        ]
        parts += [
            "<h2 id=sensors>Sensor rates</h2>",
            _table(rows, header=header),
            "<p>Measured rate: 1e6 / the median interval between consecutive time stamps.</p>",
            _img("sensor_rates", pngs["sensor_rates"], "sensor sample intervals"),
        ]
    parts.append("</body></html>\n")
    return "\n".join(parts)
