"""The perception dataset: train, validation and test splits of an episode configuration
(the ``perception`` preset) by scene seed, so that no test room is seen in training, and
a second test set under a held-out appearance shift.

Each split is a dataset (:func:`fwavsim.dataset.generate`: parallel workers, manifest,
resumable) under ``DIR/<split>/``. Episode ``i`` of split ``s`` is built in the room of
scene seed ``SCENE_SEEDS[s] + i`` (``scene.seed_per_episode``); the bases lie
:data:`MAX_EPISODES` apart, so the splits share no scene seed. ``train``, ``val`` and
``test`` draw textures from :data:`TRAIN_FAMILIES`; ``test_shift`` is ``test`` with the
texture patterns of :data:`SHIFT_FAMILIES` only: the same scene seeds, appearance seed and
run seed, so the same rooms, distractors, colours, lights, exposure, flight and sensor
noise (the texture patterns have a stream of their own,
:func:`fwavsim.world.appearance.draw_appearance`). ``DIR/splits.json`` records each
split's episodes, scene seeds and texture families.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from fwavsim import _json
from fwavsim.config.loader import episode_from_dict
from fwavsim.config.schema import EpisodeConfig
from fwavsim.dataset import generate
from fwavsim.studies.runner import write_text

SPLITS = ("train", "val", "test", "test_shift")
MAX_EPISODES = 1_000_000  # per split: the distance between the splits' scene seeds
SCENE_SEEDS = {"train": 1_000_000, "val": 2_000_000, "test": 3_000_000, "test_shift": 3_000_000}
TRAIN_FAMILIES = ("noise", "stripes", "checker")
SHIFT_FAMILIES = ("wood",)
# The appearance seeds (test_shift is test in other texture patterns) and the run seeds'
# offsets from the config's seed (wind, initial state, sensor noise).
APPEARANCE_SEEDS = {"train": 11, "val": 12, "test": 13, "test_shift": 13}
RUN_SEEDS = {"train": 0, "val": 1, "test": 2, "test_shift": 2}
DEFAULT_EPISODES = {"train": 160, "val": 20, "test": 40, "test_shift": 40}


@dataclass(frozen=True)
class Split:
    """One split: its name, episode count, first scene seed, texture families and the
    appearance seed."""

    name: str
    episodes: int
    scene_seed: int
    families: tuple[str, ...]
    appearance_seed: int

    @property
    def scene_seeds(self) -> list[int]:
        """The scene seed of each of the split's episodes, in order."""
        return [self.scene_seed + i for i in range(self.episodes)]


def plan(episodes: dict[str, int]) -> list[Split]:
    """The splits for ``episodes`` (split name -> count; absent or 0: left out). A
    ``test_shift`` takes the rooms of ``test``, so it cannot have more episodes."""
    unknown = set(episodes) - set(SPLITS)
    if unknown:
        raise ValueError(f"unknown split(s) {sorted(unknown)}: known {list(SPLITS)}")
    for name, n in episodes.items():
        if not 0 <= n < MAX_EPISODES:
            raise ValueError(f"{name}: {n} episodes; allowed 0-{MAX_EPISODES - 1}")
    if episodes.get("test_shift", 0) > episodes.get("test", 0):
        raise ValueError("test_shift re-uses the rooms of test: at most as many episodes")
    return [
        Split(
            name,
            episodes[name],
            SCENE_SEEDS[name],
            SHIFT_FAMILIES if name == "test_shift" else TRAIN_FAMILIES,
            APPEARANCE_SEEDS[name],
        )
        for name in SPLITS
        if episodes.get(name, 0) > 0
    ]


def split_config(base: EpisodeConfig, split: Split) -> EpisodeConfig:
    """``base`` for ``split``: its scene seeds, texture families and appearance seed; the
    run seed offset per split (:data:`RUN_SEEDS`). ValueError if ``base`` has no
    appearance randomisation."""
    data = base.model_dump(mode="json")
    scene = data["scene"]
    if scene["appearance"] is None:
        raise ValueError("the perception splits need [scene.appearance] in the config")
    scene.update(seed=split.scene_seed, seed_per_episode=True)
    scene["appearance"].update(families=list(split.families), seed=split.appearance_seed)
    data.update(seed=base.seed + RUN_SEEDS[split.name], episodes=split.episodes)
    return episode_from_dict(data)


def generate_splits(
    base: EpisodeConfig,
    out_dir: str | Path,
    episodes: dict[str, int],
    *,
    workers: int = 1,
    resume: bool = False,
    progress: Callable[[str, dict], None] | None = None,
) -> dict:
    """Generate the splits of ``base`` into ``out_dir`` (``DIR/<split>/`` each a dataset)
    and write ``DIR/splits.json``; returns it. ``progress(split, entry)`` gets each new
    manifest entry."""
    out_dir = Path(out_dir)
    splits = plan(episodes)
    record: dict = {"format": "fwavsim-perception-1", "config": base.name, "splits": {}}
    for split in splits:
        cfg = split_config(base, split)
        manifest = generate(
            cfg,
            out_dir / split.name,
            workers=workers,
            resume=resume,
            progress=None if progress is None else (lambda e, s=split.name: progress(s, e)),
        )
        done = [e["index"] for e in manifest["episodes"] if e["status"] == "complete"]
        record["splits"][split.name] = {
            "directory": split.name,
            "episodes": split.episodes,
            "complete": len(done),
            "scene_seeds": [split.scene_seed + i for i in done],
            "families": list(split.families),
            "appearance_seed": split.appearance_seed,
        }
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text(out_dir / "splits.json", _json.dumps(record, indent=1))
    return record


def read_splits(data_dir: str | Path) -> dict:
    """``splits.json`` of a perception dataset; ValueError naming the path where it is
    absent, not JSON, or not shaped as :func:`generate_splits` writes it (each
    split a table with its ``directory``)."""
    path = Path(data_dir) / "splits.json"
    if not path.is_file():
        raise ValueError(f"{path}: missing; make the data with `fwavsim dataset perception`")
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"{path}: cannot be read as JSON: {exc}") from None
    splits = record.get("splits") if isinstance(record, dict) else None
    if not isinstance(splits, dict) or not all(
        isinstance(v, dict) and isinstance(v.get("directory"), str) for v in splits.values()
    ):
        raise ValueError(
            f'{path}: not a perception dataset\'s record ("splits": a table of splits, '
            'each with its "directory"); make it with `fwavsim dataset perception`'
        )
    return record
