"""What a sweep runs: its configuration, and one task per (scene, planner).

Scene seeds are ``first_seed, first_seed + 1, ...``; each scene's object
count and (in random target mode) its target are drawn from generators seeded
by the scene seed alone, so growing ``--scenes`` keeps the scenes already run
and a rerun plans exactly the same tasks.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from clutter_search.search import SearchConfig

#: Second entropy word of the generators, so the object count, the target and
#: the scene layout (``random_scene`` seeds its own generator with the seed) are
#: independent draws.
_COUNT_STREAM = 1
_TARGET_STREAM = 2

#: How a target mode draws each scene's target (see :func:`draw_target`).
TARGET_DRAWS = ("random", "hidden")


@dataclass(frozen=True)
class Difficulty:
    """A preset of random scenes (``--difficulty`` of simulate, sim snapshot and evaluate)."""

    #: Fewest and most objects of a scene, inclusive: a sweep draws each scene's count in it
    #: (:func:`object_count`), and so does a single scene given by its seed alone.
    objects: tuple[int, int]
    #: Objects of distractor types (``sim.DISTRACTOR_TYPES``, each type once) among them.
    unknown: int = 0
    #: Texture-less objects (``sim.TEXTURELESS_TYPES``, each type once) among them.
    textureless: int = 0


#: The presets by name. "default" is what every command does without the option (a single scene has 6
#: objects unless --objects says otherwise); "hard" puts two things the database does not know and two
#: texture-less packs among 8-14 objects (the glossy packs are among them as always).
DIFFICULTIES: dict[str, Difficulty] = {
    "default": Difficulty((4, 10)),
    "hard": Difficulty((8, 14), unknown=2, textureless=2),
}


@dataclass(frozen=True)
class EvaluationConfig:
    """Everything that makes two episodes of the same scene and planner comparable.

    A results file holds rows of one configuration (its digest is part of each
    row's key); the scene count, first seed and planner list are not part of it,
    so a sweep can be extended.
    """

    #: Fewest objects in a scene (inclusive).
    objects_min: int = 4
    #: Most objects in a scene (inclusive).
    objects_max: int = 10
    #: Object type to find in every scene (target mode), or None.
    target: str | None = None
    #: Target mode with a target drawn per scene (seeded), one of TARGET_DRAWS: "random", any
    #: object type of the scene; "hidden", one no instance of which is visible at the start.
    target_draw: str | None = None
    #: Remove and push by teleporting objects instead of the simulated UR5e.
    teleport: bool = False
    #: Observation frames per step.
    frames: int = SearchConfig.frames
    #: Actions before an episode gives up.
    max_steps: int = SearchConfig.max_steps
    #: Camera resolution, a ``clutter_search.wiring.RESOLUTIONS`` key.
    resolution: str = "full"
    #: ``objectdb.db_digest`` of the object database the episodes use.
    db_digest: str = ""
    #: ``--inject`` specs (``fault_injection``, canonical text) injected into every episode.
    inject: tuple[str, ...] = ()
    #: Objects of each scene that the database does not know (distractor types, ``random_scene(unknown=)``).
    unknown: int = 0
    #: Texture-less objects of each scene (``random_scene(textureless=)``).
    textureless: int = 0
    #: The simulated camera's real-camera effects (``sim.camera_effects.CameraEffects.parse``: none, all, names).
    camera_effects: str = "none"

    def __post_init__(self) -> None:
        if not 1 <= self.objects_min <= self.objects_max:
            raise ValueError(f"objects: need 1 <= min <= max, got {self.objects_min}-{self.objects_max}")
        if self.target is not None and self.target_draw is not None:
            raise ValueError("give either a target or a target mode, not both")
        if self.target_draw is not None and self.target_draw not in TARGET_DRAWS:
            raise ValueError(f"unknown target mode {self.target_draw!r}; valid: {', '.join(TARGET_DRAWS)}")
        if self.unknown < 0 or self.textureless < 0:
            raise ValueError(f"unknown and textureless must be >= 0, got {self.unknown} and {self.textureless}")
        if self.unknown + self.textureless > self.objects_min:
            raise ValueError(f"unknown={self.unknown} and textureless={self.textureless} objects do not fit among "
                             f"the {self.objects_min} of the smallest scene")
        from clutter_search.fault_injection import parse_injects

        parse_injects(self.inject)

    @property
    def target_mode(self) -> bool:
        return self.target is not None or self.target_draw is not None

    def as_dict(self) -> dict[str, Any]:
        """The fields; ``inject``, ``unknown``, ``textureless`` and ``camera_effects`` only when set, so sweeps
        without them keep the digest they had before these fields existed."""
        fields = dataclasses.asdict(self)
        for name in ("inject", "unknown", "textureless"):
            if not fields[name]:
                del fields[name]
        if fields["camera_effects"] == "none":
            del fields["camera_effects"]
        return fields

    def digest(self) -> str:
        """First 16 hex digits of the SHA-256 of the canonical JSON of the fields."""
        text = json.dumps(self.as_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]

    def search_config(self, target: str | None) -> SearchConfig:
        """The loop's settings for one episode (no per-step images: a sweep keeps only the logs)."""
        return SearchConfig(frames=self.frames, max_steps=self.max_steps, target=target, save_images=False)

    def inject_specs(self) -> tuple[Any, ...]:
        """The ``fault_injection.InjectSpec`` of ``inject``."""
        from clutter_search.fault_injection import parse_injects

        return parse_injects(self.inject)

    def describe(self) -> str:
        """One line for people: objects, target, arm, frames, resolution."""
        target = (self.target if self.target is not None else "all known objects" if self.target_draw is None
                  else f"a {self.target_draw} object type of each scene")
        objects = (f"{self.objects_min}" if self.objects_min == self.objects_max
                   else f"{self.objects_min}-{self.objects_max}")
        hard = "".join(f", {n} {what}" for n, what in ((self.unknown, "unknown"), (self.textureless, "texture-less"))
                       if n)
        return (f"objects {objects}{hard}, target: {target}, "
                f"{'teleport' if self.teleport else 'simulated UR5e'}, {self.frames} frame(s) per step, "
                f"at most {self.max_steps} steps, {self.resolution} resolution"
                + (f", injected: {', '.join(self.inject)}" if self.inject else "")
                + (f", camera effects: {self.camera_effects}" if self.camera_effects != "none" else ""))


@dataclass(frozen=True)
class EpisodeTask:
    """One episode to run: scene ``seed`` with ``n_objects`` objects, searched with one planner.

    The worker builds the scene (``sim.random_scene(seed, n_objects)``) and, in
    a drawn target mode, draws its target (:func:`draw_target`), so planning
    a sweep of thousands of scenes costs nothing.
    """

    seed: int
    n_objects: int
    planner: str
    #: Of the n_objects, how many of distractor and of texture-less types (``EvaluationConfig``).
    unknown: int = 0
    textureless: int = 0

    @property
    def key(self) -> tuple[int, str]:
        return self.seed, self.planner

    @property
    def scene_name(self) -> str:
        """The scene's name, as ``sim.random_scene`` gives it (``sim.scenes.random_scene_name``)."""
        from clutter_search.sim.scenes import random_scene_name

        return random_scene_name(self.seed, self.n_objects, self.unknown, self.textureless)

    def scene(self) -> Any:
        """The task's ``sim.SceneSpec``."""
        from clutter_search.sim import random_scene

        return random_scene(self.seed, self.n_objects, unknown=self.unknown, textureless=self.textureless)

    @property
    def run_id(self) -> str:
        """``<scene name>-<planner>``: unique within a results folder (one configuration)."""
        return f"{self.scene_name}-{self.planner}"

    def __str__(self) -> str:
        return self.run_id


@dataclass(frozen=True)
class Sweep:
    """A planned sweep: its configuration, the database to load, and its tasks in run order."""

    config: EvaluationConfig
    #: Object database file, or None for the shipped one (resolved on each worker's machine).
    db_path: str | os.PathLike[str] | None
    tasks: tuple[EpisodeTask, ...]


def object_count(seed: int, objects_min: int, objects_max: int) -> int:
    """The object count of scene ``seed``, uniform over [objects_min, objects_max]."""
    rng = np.random.default_rng([seed, _COUNT_STREAM])
    return int(rng.integers(objects_min, objects_max + 1))


def draw_target(scene: Any, seed: int, known: tuple[str, ...], visible: Mapping[str, float] | None = None,
                hidden_below: float = SearchConfig.visible_fraction_min) -> str:
    """An object type of ``scene`` that the database knows, drawn with the scene seed.

    visible: type name -> largest visible fraction of its instances at the
    start (ground truth), for the "hidden" draw: the draw is then among the
    types below ``hidden_below``, or, when every type shows, the least visible one.
    """
    names = sorted({pl.type_name for pl in scene.placements} & set(known))
    if not names:
        raise ValueError(f"scene {scene.name} has no object type the database knows")
    if visible is not None:
        hidden = [n for n in names if visible.get(n, 0.0) < hidden_below]
        names = hidden or [min(names, key=lambda n: (visible.get(n, 0.0), n))]
    return names[int(np.random.default_rng([seed, _TARGET_STREAM]).integers(len(names)))]


def plan_sweep(config: EvaluationConfig, *, scenes: int, first_seed: int, planners: tuple[str, ...],
               db_path: str | os.PathLike[str] | None = None, check_fit: bool = True) -> Sweep:
    """Tasks scene by scene, each scene with every planner (so partial sweeps compare planners).

    check_fit: build one scene of ``objects_max`` objects first, so that a
    count the shelf cannot hold, or more unknown or texture-less objects than
    the set has, fail here (ValueError) rather than in every episode (a
    failing ``random_scene`` takes a while to give up). Near the shelf's
    capacity one seed may fail where the next fits: up to ``_FIT_SEEDS``
    seeds are tried (a hard scene already tries several draws of its seed).
    """
    if scenes < 1:
        raise ValueError(f"scenes must be at least 1, got {scenes}")
    if check_fit:
        _check_fit(config, first_seed)
    tasks = [EpisodeTask(seed, object_count(seed, config.objects_min, config.objects_max), planner,
                         config.unknown, config.textureless)
             for seed in range(first_seed, first_seed + scenes) for planner in planners]
    return Sweep(config, db_path, tuple(tasks))


#: Seeds :func:`plan_sweep` tries before it calls a scene size impossible.
_FIT_SEEDS = 3


def _check_fit(config: EvaluationConfig, first_seed: int) -> None:
    """The last ShelfFullError unless one of the first _FIT_SEEDS scenes of objects_max objects can be built."""
    from clutter_search.sim import random_scene
    from clutter_search.sim.scenes import ShelfFullError

    for seed in range(first_seed, first_seed + _FIT_SEEDS):
        try:
            random_scene(seed, config.objects_max, unknown=config.unknown, textureless=config.textureless)
            return
        except ShelfFullError as exc:  # any other ValueError (more than the set has) is the same for every seed
            last = exc
    raise last
