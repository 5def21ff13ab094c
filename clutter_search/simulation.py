"""One simulated search episode, wired: SimWorld, perception, grid map, planner, arm, log.

The entry points (``clutter-search simulate``, ``make demo``, the episode
benchmark, the end-to-end test) all come through :func:`simulate_episode`,
so they run exactly the same loop.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clutter_search.episode_log import EpisodeLog, make_run_dir, new_run_id
from clutter_search.search import EpisodeResult, SearchConfig, run_episode

logger = logging.getLogger(__name__)

#: Image sizes of ``--resolution``; focal length scales with the width.
RESOLUTIONS: dict[str, tuple[int, int]] = {"full": (1024, 768), "half": (512, 384)}


@dataclass(frozen=True)
class SimulationSpec:
    """What to simulate.

    scene: a ``sim.SceneSpec``. planner: a ``planners.PLANNERS`` name.
    resolution: a RESOLUTIONS key. teleport: remove/push by teleporting
    (no arm motion). noise: sensor noise on the renders (seeded), so the k
    frames of a step differ. db_path: object database (None: the default).
    feature: recogniser feature name (None: the recogniser's default).
    """

    scene: Any
    planner: str = "closest-first"
    config: SearchConfig = SearchConfig()
    resolution: str = "full"
    teleport: bool = False
    noise: bool = True
    db_path: str | os.PathLike[str] | None = None
    feature: str | None = None


def check_choice(kind: str, value: str | None, valid: list[str] | tuple[str, ...]) -> None:
    """ValueError listing the valid names when ``value`` is not one of them."""
    if value is not None and value not in valid:
        raise ValueError(f"unknown {kind} {value!r}; valid: {', '.join(valid)}")


def scene_record(scene: Any) -> dict[str, Any]:
    return {
        "name": scene.name,
        "seed": scene.seed,
        "placements": [dataclasses.asdict(pl) | {"key": pl.key} for pl in scene.placements],
    }


def simulate_episode(
    spec: SimulationSpec,
    out_dir: str | os.PathLike[str] = "runs",
    *,
    run_id: str | None = None,
    db: Any = None,
    recognizer: Any = None,
) -> tuple[EpisodeResult, Path]:
    """Run one episode in a fresh SimWorld; returns (result, run directory).

    db, recognizer: prebuilt ones to reuse across episodes (benchmarks);
    None builds them from ``spec.db_path`` / ``spec.feature``.
    """
    from clutter_search.objectdb import db_digest, default_db_path, load_db
    from clutter_search.perception_cycle import PerceptionCycle, build_recognizer
    from clutter_search.search_state import GridMapper
    from clutter_search.sim import Bumblebee2Config, SimWorld
    from planners import PLANNERS

    check_choice("planner", spec.planner, sorted(PLANNERS))
    check_choice("resolution", spec.resolution, list(RESOLUTIONS))
    if db is None:
        db = load_db(spec.db_path if spec.db_path is not None else default_db_path())
    check_choice("target", spec.config.target, list(db.names))
    config = spec.config
    if config.known_names is None:
        config = dataclasses.replace(config, known_names=tuple(db.names))
    if recognizer is None:
        recognizer = build_recognizer(db, spec.feature)
    camera_config = Bumblebee2Config().at_resolution(*RESOLUTIONS[spec.resolution])

    run_dir = make_run_dir(out_dir, run_id or new_run_id(spec.scene.name, spec.planner))
    logger.info("episode %s: scene %s, planner %s, %s, log %s", run_dir.name, spec.scene.name,
                spec.planner, "teleport" if spec.teleport else "simulated UR5e", run_dir / "episode.jsonl")
    with SimWorld(spec.scene, camera_config=camera_config, noise=spec.noise) as world, \
            EpisodeLog(run_dir) as log:
        if config.shelf is None:
            config = dataclasses.replace(config, shelf=world.shelf)
        log.start(
            config=config,
            scene=scene_record(spec.scene),
            seed=spec.scene.seed,
            db_digest=db_digest(db),
            planner=spec.planner,
            resolution=spec.resolution,
            image_size=camera_config.image_size,
            teleport=spec.teleport,
            noise=spec.noise,
            camera="sim",
            arm="teleport" if spec.teleport else "sim",
            object_db=str(db.path),
        )
        if spec.teleport:
            from clutter_search.sim.teleport import TeleportArm

            arm: Any = TeleportArm(world)
        else:
            from clutter_search.sim.arm import SimArm

            arm = SimArm.in_world(world)
        mapper = GridMapper(world.shelf, {e.name: e.size_m for e in db})

        def truth() -> list[Any]:
            return [t for t in world.ground_truth() if world.in_shelf(t.key)]

        try:
            with PerceptionCycle(world.camera.calibration, world.cam2shelf, recognizer) as perceive:
                result = run_episode(world.camera, arm, perceive, PLANNERS[spec.planner], config, log,
                                     mapper=mapper, truth=truth)
        finally:
            close = getattr(arm, "close", None)
            if close is not None:
                close()
    return result, run_dir
