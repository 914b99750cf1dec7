"""Import what the tests and studies import, once after the install, so that Python writes
their bytecode (the Makefile lets it) while numba compiles the kernels beside it: a
compileall of the whole environment (20 000 files, most never imported) took 90 s here."""

import importlib

MODULES = [
    "torch",
    "matplotlib.pyplot",
    "scipy.stats",
    "scipy.optimize",
    "mujoco",
    "numba",
    "pyarrow.parquet",
    "pyarrow.csv",
    "gymnasium",
    "stable_baselines3",
    "rerun",
    "casadi",
    "shapely",
    "transformers.models.segformer",
    "ray",
    "cyclonedds.domain",
    "rclpy",
    "typer",
    "rich",
    "pydantic",
    "PIL.Image",
    "mcap.reader",
    "rosbags.rosbag2",
    "hypothesis",
    "pytest",
    "xdist",
    "fwavsim.cli",
    "fwavsim.pipeline",
    "fwavsim.studies.forces.study",
]

for name in MODULES:
    importlib.import_module(name)
