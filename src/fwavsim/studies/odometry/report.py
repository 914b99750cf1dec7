"""The odometry study's ``table.md`` (Tables IV and V beside the paper's, the ablations,
the motion levels) and Fig. 9 (estimated and true trajectories), from its results."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fwavsim.studies.runner import markdown_rows, write_file

_ROWS = (
    ("ate_m", "ATE RMSE, SE(3) [m]", "{:.3f}"),
    ("drift_m_s", "drift [m/s]", "{:.3f}"),
    ("rot_drift_deg_s", "rotation drift [deg/s]", "{:.2f}"),
    ("ms", "runtime [ms per frame or scan]", "{:.1f}"),
)


def _cells(results: dict, variant: str = "nominal") -> list[dict]:
    return [e for e in results["table"] if e["variant"] == variant]


def _stat(entry: dict | None, key: str, fmt: str) -> str:
    s = None if entry is None else entry.get(key)
    if s is None:
        return "—"
    return f"{fmt.format(s['mean'])} ± {fmt.format(s['std'])}"


def _failures(results: dict, cell: dict, run: str) -> str:
    rows = [
        r for r in results["rows"] if all(r[k] == cell[k] for k in ("scene", "motion", "variant"))
    ]
    ran = [r for r in rows if r.get(f"{run}_failed") is not None]
    failed = sum(bool(r[f"{run}_failed"]) for r in ran)
    flights_failed = sum(r["termination"] == "failed" for r in rows)
    text = f"{failed}/{len(ran)}"
    return text + (f" ({flights_failed} flights failed)" if flights_failed else "")


def _block(results: dict, run: str, paper: dict | None, extra=()) -> list[str]:
    cells = _cells(results)
    head = [f"{c['scene']}, {c['motion']}" for c in cells]
    paper_cols = ["paper, low", "paper, high"] if paper else []
    rows = []
    for key, label, fmt in (*_ROWS[:1], *extra, *_ROWS[1:]):
        row = [_stat(c, f"{run}_{key}", fmt) for c in cells]
        if paper:
            row += [
                f"{paper[m][key][0]} ± {paper[m][key][1]}" if key in paper[m] else "—"
                for m in ("low", "high")
            ]
        rows.append([label, *row])
    fails = [_failures(results, c, run) for c in cells]
    rows.append(["failed (lost, or ATE > 1 m)", *fails, *["—"] * len(paper_cols)])
    return markdown_rows(["metric", *head, *paper_cols], rows)


def _ablations(results: dict) -> list[str]:
    """Paired by seed: each change's effect on the same flight."""
    lines = [
        "| scene | pipeline | what changes | ATE as recorded [m] | ATE changed [m] | "
        "paired difference [m] | failed, recorded → changed |",
        "|---|---|---|---|---|---|---|",
    ]
    rows = results["rows"]
    pipelines = results["settings"]["pipelines"]
    changes = [
        (p, "instantaneous scans (no motion distortion)", "lidar-instant", p)
        for p in pipelines
        if p != "vio"
    ]
    if "vio" in pipelines:
        changes.append(("vio", "global shutter, no motion blur", "camera-global", "vio"))
    changes += [
        (p, "IMU without the wingbeat vibration", "nominal", p + "+smooth-imu")
        for p in ("rko-lio", "vio")
        if p in pipelines
    ]
    for scene in results["settings"]["scenes"]:
        base = {
            r["seed"]: r
            for r in rows
            if r["scene"] == scene and r["motion"] == "high" and r["variant"] == "nominal"
        }
        for run, what, variant, other in changes:
            changed = {
                r["seed"]: r
                for r in rows
                if r["scene"] == scene and r["motion"] == "high" and r["variant"] == variant
            }
            if not changed or not base:
                continue
            a = [base[k].get(f"{run}_ate_m") for k in sorted(base)]
            b = [changed[k].get(f"{other}_ate_m") for k in sorted(base) if k in changed]
            pairs = [(x, y) for x, y in zip(a, b) if x is not None and y is not None]
            diff = np.array([y - x for x, y in pairs])
            fa = sum(bool(base[k].get(f"{run}_failed")) for k in base)
            fb = sum(bool(changed[k].get(f"{other}_failed")) for k in changed)
            lines.append(
                f"| {scene} | {run} | {what} | {_mean_std(a)} | {_mean_std(b)} | "
                f"{_mean_std(diff) if len(diff) else '—'} | {fa}/{len(base)} → "
                f"{fb}/{len(changed)} |"
            )
    return lines


def _mean_std(values) -> str:
    x = np.array([v for v in values if v is not None], dtype=float)
    if not len(x):
        return "—"
    return f"{x.mean():.3f} ± {x.std(ddof=1) if len(x) > 1 else 0.0:.3f}"


def odometry_table(results: dict) -> str:
    """``table.md``: Table IV (the VIO), Table V (the LiDAR pipelines), the paper's
    numbers beside ours, the ablations and the measured motion of each cell."""
    pipelines = results["settings"]["pipelines"]
    paper = results["paper"]
    out = [
        "# Odometry study (fwavsim study odometry)",
        "",
        "Mean ± std over the flights that tracked; failures counted separately. The "
        "paper's numbers are the paper's (its scene is not stated), not ours.",
        "",
    ]
    if "vio" in pipelines:
        out += [f"## Table IV: visual-inertial odometry, {results['labels']['vio']}", ""]
        out += _block(
            results, "vio", paper["vio"], extra=(("ate_sim3_m", "ATE RMSE, Sim(3) [m]", "{:.3f}"),)
        )
        out += ["", f"Paper: {paper['vio']['label']}.", ""]
    lidar = [p for p in pipelines if p != "vio"]
    if lidar:
        out += ["## Table V: LiDAR and LiDAR-inertial odometry (sweep scans, deskewed)", ""]
        for p in lidar:
            out += [f"### {results['labels'][p]}", ""]
            out += _block(results, p, paper["lio"] if p == "rko-lio" else None)
            out.append("")
        out += [f"Paper: {paper['lio']['label']}; RKO-LIO is our stand-in for it.", ""]
    if any(e["variant"] != "nominal" for e in results["table"]):
        out += ["## Ablations at high motion: the same flights, one thing changed", ""]
        out += _ablations(results)
        out.append("")
    out += [
        "## The motion of each cell (measured)",
        "",
        "Body rates split at 0.4 x the wingbeat frequency: the flight's own rotation "
        "below, the wingbeat rocking above.",
        "",
        "| scene, motion | mean speed [m/s] | peak speed [m/s] | body rate RMS [deg/s] "
        "| body rate peak [deg/s] | wingbeat rocking RMS [deg/s] | turbulence sigma [m/s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in _cells(results):
        out.append(
            f"| {c['scene']}, {c['motion']} | "
            + " | ".join(
                _stat(c, k, "{:.2f}")
                for k in (
                    "speed_mean_m_s",
                    "speed_max_m_s",
                    "rate_rms_deg_s",
                    "rate_max_deg_s",
                    "rocking_rms_deg_s",
                    "turbulence_m_s",
                )
            )
            + " |"
        )
    return "\n".join(out) + "\n"


def figure9(out: Path, results: dict) -> list[Path]:
    """Fig. 9: per nominal cell, the first flight's true LiDAR (and IMU) path from above
    with each pipeline's estimate after SE(3) alignment (dotted where the run failed),
    within the truth's extent; ``figures/fig9_trajectories.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from evo.core.trajectory import PoseTrajectory3D

    from fwavsim.io.export import sensor_mounts
    from fwavsim.io.png import PNG_METADATA
    from fwavsim.io.reader import Episode
    from fwavsim.studies.odometry.eval import sensor_poses

    cells = [c for c in results["table"] if c["variant"] == "nominal"]
    if not cells:
        return []
    fig, axes = plt.subplots(1, len(cells), figsize=(4.2 * len(cells), 4.2), squeeze=False)
    for ax, c in zip(axes[0], cells):
        slug = next(
            s["directory"]
            for s in _study_cells(out)
            if s["labels"] == {"scene": c["scene"], "motion": c["motion"], "variant": "nominal"}
        )
        estimates = sorted((out / "estimates" / Path(slug).name).glob("*"))
        if not estimates:
            continue
        ep = Episode(out / slug / estimates[0].name)
        mounts = sensor_mounts(ep.meta)
        row = next(
            r
            for r in results["rows"]
            if r["seed"] == 0 and all(r[k] == c[k] for k in ("scene", "motion", "variant"))
        )
        truth_drawn = False
        for tum in sorted(estimates[0].glob("*.tum")):
            rows = np.loadtxt(tum, ndmin=2)
            if len(rows) < 3 or not np.all(np.isfinite(rows)):
                continue
            t_us = np.round(rows[:, 0] * 1e6)
            frame = mounts["imu"] if tum.stem.startswith("vio") else mounts["lidar"]
            truth = sensor_poses(ep, t_us, frame)
            est = PoseTrajectory3D(rows[:, 1:4], rows[:, [7, 4, 5, 6]], rows[:, 0])
            ref = PoseTrajectory3D(poses_se3=list(truth), timestamps=rows[:, 0])
            est.align(ref)
            if not truth_drawn:
                ax.plot(truth[:, 0, 3], truth[:, 1, 3], "k-", lw=2.0, label="ground truth")
                lo, hi = truth[:, :2, 3].min(axis=0) - 0.5, truth[:, :2, 3].max(axis=0) + 0.5
                truth_drawn = True
            failed = bool(row.get(f"{tum.stem}_failed"))
            ax.plot(
                est.positions_xyz[:, 0],
                est.positions_xyz[:, 1],
                ":" if failed else "-",
                lw=1.0,
                label=tum.stem + (" (failed)" if failed else ""),
            )
        if truth_drawn:  # the truth's extent: a diverged estimate leaves it
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
        ax.set(
            title=f"{c['scene']}, {c['motion']} motion",
            xlabel="x [m]",
            ylabel="y [m]",
            aspect="equal",
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "figures" / "fig9_trajectories.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_file(path, lambda p: fig.savefig(p, dpi=110, format="png", metadata=PNG_METADATA))
    plt.close(fig)
    return [path]


def _study_cells(out: Path) -> list[dict]:
    import json

    return json.loads((out / "study.json").read_text())["cells"]
