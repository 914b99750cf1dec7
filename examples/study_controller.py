"""Your own controller in the control benchmark: a factory that builds it, named in the
config as ``controller = {type = "custom", factory = "examples/study_controller.py:make"}``,
so every worker of the study builds its own. Run (from the repository root):

    .venv/bin/python examples/study_controller.py

or the same through the command line, with a config whose controller is the one above.

The controller is the template's (``fwavsim/control/controller_template.py``): a PD
position loop with a velocity feed-forward of the reference, whose thrust vector and
moments go through the built-in allocation of the cascaded PID (``HoverPID.wrench`` /
``command``), so only the outer loop is yours. Copy the template and swap ``update`` for
anything with ``rate_hz`` and ``update(t_s, state, reference) -> WingbeatCommand``.
"""

from __future__ import annotations

from pathlib import Path

from fwavsim.config.loader import load_episode
from fwavsim.control.controller_template import make
from fwavsim.studies.control.study import control_cells, control_metrics
from fwavsim.studies.runner import Cell, run_study

HERE = Path(__file__).resolve()
__all__ = ["main", "make"]  # make: the factory the config names, loaded from this file


def main(
    out_dir: str | Path = "runs/study-own-controller",
    duration_s: float = 18.0,
    seeds: int = 2,
    workers: int = 0,
) -> dict:
    """hover-pid against your controller in still air and a 1 m/s wind."""
    base = load_episode("control-figure-eight").model_dump(mode="json")
    base["duration_s"] = duration_s
    cells = control_cells(base, ["hover-pid"], [0.0, 1.0])
    mine = {"type": "custom", "factory": f"{HERE}:make", "params": {"kp": 25.0, "kd": 9.0}}
    cells += [
        Cell(
            {"controller": "position-pd", "wind_m_s": c.labels["wind_m_s"]},
            c.config.model_validate({**c.config.model_dump(), "controller": mine}),
        )
        for c in cells
    ]
    result = run_study(cells, out_dir, seeds=seeds, metrics=control_metrics, workers=workers)
    for entry in result.table:
        print(entry["controller"], entry["wind_m_s"], "RMSE", round(entry["rmse_m"]["mean"], 4))
    return {(e["controller"], e["wind_m_s"]): e for e in result.table}


if __name__ == "__main__":
    main()
