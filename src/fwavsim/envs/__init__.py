"""Gymnasium environments (docs/rl.md): importing this package registers them.

- ``fwavsim/Hover-v0``: :class:`fwavsim.envs.flight.HoverEnv`;
- ``fwavsim/FigureEight-v0``: :class:`fwavsim.envs.flight.FigureEightEnv`.

``gymnasium.make("fwavsim/FigureEight-v0", **fields)`` takes any
:class:`~fwavsim.config.schema.FlightEnvConfig` field, or ``config=`` a TOML path;
:func:`fwavsim.envs.vector.make_vector` steps many vehicles on threads.
"""

import gymnasium

ENV_IDS = {
    "fwavsim/Hover-v0": "fwavsim.envs.flight:HoverEnv",
    "fwavsim/FigureEight-v0": "fwavsim.envs.flight:FigureEightEnv",
}

for _id, _entry in ENV_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(_id, entry_point=_entry, disable_env_checker=False)
