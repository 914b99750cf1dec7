"""Step-rate benchmark (same as `fwavsim bench`): bare mj_step vs the full fwavsim step.

Run: .venv/bin/python benchmarks/bench_step.py [vehicle] [seconds]
"""

import sys

from fwavsim.diagnostics.bench import bench_step

if __name__ == "__main__":
    vehicle = sys.argv[1] if len(sys.argv) > 1 else "fwavsim-default"
    seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 1.0
    r = bench_step(vehicle, seconds)
    print(f"vehicle {r.vehicle}, dt {r.dt_s:g} s, {r.n_strips} strips per wing")
    print(f"(a) bare mj_step          {r.bare_steps_per_s:12,.0f} steps/s")
    print(f"(b) full step             {r.full_steps_per_s:12,.0f} steps/s  b/a = {r.ratio:.2f}")
    print(
        f"(b') full, sampled wind   {r.full_sampled_wind_steps_per_s:12,.0f} steps/s  "
        f"b'/a = {r.ratio_sampled_wind:.2f}"
    )
    print(f"real-time factor at dt: {r.real_time_factor:.1f}")
