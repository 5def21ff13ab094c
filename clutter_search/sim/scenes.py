"""Scene specifications: which objects stand where on the shelf.

Positions are in the shelf frame (origin at the front-left corner of the
compartment floor, x right, y into the shelf, z up), of the object's
footprint centre; ``level`` 0 is the compartment floor, 1 the shelf above.
A :class:`SceneSpec` is plain data; :class:`clutter_search.sim.world.SimWorld`
builds and settles it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from clutter_search.interfaces import ShelfGeometry
from clutter_search.sim.objects import DISTRACTOR_TYPES, OBJECT_TYPES, TEXTURELESS_TYPES, object_type


@dataclass(frozen=True)
class ObjectPlacement:
    """One object instance: type, instance number (from 0), footprint centre
    (x_m, y_m) in the shelf frame, yaw about z in degrees, shelf level."""

    type_name: str
    instance: int
    x_m: float
    y_m: float
    yaw_deg: float = 0.0
    level: int = 0

    @property
    def key(self) -> str:
        """``name#instance``, as ObjectLocation.key."""
        return f"{self.type_name}#{self.instance}"


@dataclass(frozen=True)
class SceneSpec:
    """A named arrangement of objects; ``seed`` is set for random scenes."""

    name: str
    placements: tuple[ObjectPlacement, ...]
    seed: int | None = None

    def __post_init__(self) -> None:
        keys = [pl.key for pl in self.placements]
        if len(set(keys)) != len(keys):
            duplicates = sorted(k for k in keys if keys.count(k) > 1)
            raise ValueError(f"scene {self.name!r}: duplicate instance keys {duplicates}")
        for pl in self.placements:
            object_type(pl.type_name)


def _pl(name: str, x: float, y: float, yaw: float = 0.0, instance: int = 0, level: int = 0) -> ObjectPlacement:
    return ObjectPlacement(name, instance, x, y, yaw, level)


def fridge_default() -> SceneSpec:
    """Six objects; the tea box and the soda can stand fully hidden behind
    the cereal box and the milk carton (thesis Figure 3.1: the hidden tea)."""
    return SceneSpec(
        "fridge-default",
        (
            _pl("cereal_box", 0.20, 0.09, 0.0),
            _pl("milk_carton", 0.43, 0.08, 0.0),
            _pl("juice_carton", 0.545, 0.14, -10.0),
            _pl("ketchup_bottle", 0.065, 0.10),
            _pl("tea_box", 0.19, 0.30, 5.0),
            _pl("soda_can", 0.49, 0.31),
        ),
    )


def _mirror_yaw(type_name: str, x: float, y: float) -> float:
    """Yaw putting the type's front face at the mirror angle of the default camera and lamp."""
    from clutter_search.sim.camera import Bumblebee2Config, LightConfig
    from clutter_search.sim.glossy import mirror_yaw_deg

    obj = object_type(type_name)
    cam = Bumblebee2Config().left2shelf()[:3, 3]
    yaw = 0.0
    for _ in range(3):  # the face centre moves with yaw; iterate to the fixed point
        half_depth = 0.5 * obj.size_m[1]
        front = np.array([x + half_depth * math.sin(math.radians(yaw)), y - half_depth * math.cos(math.radians(yaw))])
        yaw = mirror_yaw_deg(front[0], front[1], 0.5 * obj.size_m[2], cam, LightConfig())
    return round(yaw, 2)


def thesis_a() -> SceneSpec:
    """Five different objects, all in view; the glossy cookie box faces the
    camera at the mirror angle, so it is recognisable only after a push."""
    return SceneSpec(
        "thesis-a",
        (
            _pl("cereal_box", 0.11, 0.17, 8.0),
            _pl("cookie_box", 0.29, 0.12, _mirror_yaw("cookie_box", 0.29, 0.12)),
            _pl("tea_box", 0.45, 0.07, -6.0),
            _pl("juice_carton", 0.43, 0.29, -12.0),
            _pl("soda_can", 0.555, 0.17),
        ),
    )


def thesis_b() -> SceneSpec:
    """Six objects, three fully hidden behind the front row."""
    return SceneSpec(
        "thesis-b",
        (
            _pl("cereal_box", 0.15, 0.09, 0.0),
            _pl("milk_carton", 0.34, 0.08, 0.0),
            _pl("juice_carton", 0.46, 0.09, 0.0),
            _pl("tea_box", 0.14, 0.30, 0.0),
            _pl("soda_can", 0.37, 0.30),
            _pl("cream_carton", 0.53, 0.31, 0.0),
        ),
    )


def thesis_c() -> SceneSpec:
    """As thesis-b, and the hidden glossy cookie box stands at the mirror
    angle: once its occluder is gone it still needs a push."""
    b = thesis_b()
    placements = list(b.placements)
    placements[3] = _pl("cookie_box", 0.15, 0.30, _mirror_yaw("cookie_box", 0.15, 0.30))
    return SceneSpec("thesis-c", tuple(placements))


SCENES: dict[str, Callable[[], SceneSpec]] = {
    "fridge-default": fridge_default,
    "thesis-a": thesis_a,
    "thesis-b": thesis_b,
    "thesis-c": thesis_c,
}


def scene_by_name(name: str, *, seed: int | None = None, n_objects: int = 6) -> SceneSpec:
    """A named scene, or ``"random"`` with a seed; ValueError listing the names."""
    if name == "random":
        return random_scene(0 if seed is None else seed, n_objects)
    try:
        return SCENES[name]()
    except KeyError:
        raise ValueError(f"unknown scene {name!r}; valid: {', '.join([*SCENES, 'random'])}") from None


#: Depths (y, metres) of the front-to-back rows of random scenes.
_ROW_Y_M = (0.08, 0.19, 0.31)
_WALL_GAP_M = 0.012
_OBJECT_GAP_M = 0.015
#: Sideways step of the compacting slide (scenes with unknown or texture-less objects), metres.
_SLIDE_STEP_M = 0.005


def _footprint(type_name: str, x: float, y: float, yaw_deg: float, grow_m: float) -> np.ndarray:
    """4x2 corners of the (grown) footprint rectangle in the shelf x-y plane."""
    w, d, _ = object_type(type_name).size_m
    hw, hd = 0.5 * w + grow_m, 0.5 * d + grow_m
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    local = np.array([[-hw, -hd], [hw, -hd], [hw, hd], [-hw, hd]])
    return local @ np.array([[c, s], [-s, c]]) + (x, y)


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex polygons (Nx2) overlap (separating-axis test)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for nx, ny in np.column_stack([-edges[:, 1], edges[:, 0]]):
            pa, pb = a @ (nx, ny), b @ (nx, ny)
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


class ShelfFullError(ValueError):
    """:func:`random_scene` found no arrangement of the objects on the shelf (another seed may have one)."""


def random_scene_name(seed: int, n_objects: int, unknown: int = 0, textureless: int = 0) -> str:
    """The name :func:`random_scene` gives: ``random-SEED-N``, then ``-uK`` and ``-tT`` where they are not 0."""
    return f"random-{seed}-{n_objects}" + (f"-u{unknown}" if unknown else "") + (f"-t{textureless}" if textureless
                                                                               else "")


def random_scene(seed: int, n_objects: int, shelf: ShelfGeometry = ShelfGeometry(), *, unknown: int = 0,
                 textureless: int = 0) -> SceneSpec:
    """A random arrangement in front-to-back rows, so objects occlude each other.

    Types are drawn with replacement (two of the same type happen) from the
    textured groceries (:data:`OBJECT_TYPES`), yaw within +-25 deg;
    footprints (rectangles, grown by half the minimum gap) never overlap and
    stay inside the compartment. Same seed, same scene. Of the
    ``n_objects``, ``unknown`` are of distractor types and ``textureless``
    of texture-less types, each such type at most once; they are drawn, and
    placed, first. With both 0 the scene is the one this function gave
    before those types existed (the same generator draws).
    ValueError when more are asked for than the set has (listing what
    exists) or than ``n_objects``; ShelfFullError (a ValueError) when the
    objects cannot be placed (with unknown or texture-less objects, after up
    to ``_HARD_STREAMS`` draws of the seed).
    """
    if n_objects < 0:
        raise ValueError(f"n_objects must be >= 0, got {n_objects}")
    fits = shelf.height_m - 0.02
    distractors = sorted(n for n, t in DISTRACTOR_TYPES.items() if t.size_m[2] <= fits)
    plain = sorted(n for n, t in TEXTURELESS_TYPES.items() if t.size_m[2] <= fits)
    for what, asked, names in (("unknown", unknown, distractors), ("textureless", textureless, plain)):
        if not 0 <= asked <= len(names):
            raise ValueError(f"{what}={asked}: the object set has {len(names)} such types that fit a "
                             f"{shelf.height_m} m compartment, each used at most once: {', '.join(names)}")
    if unknown + textureless > n_objects:
        raise ValueError(f"unknown={unknown} and textureless={textureless} objects do not fit among {n_objects}")
    name = random_scene_name(seed, n_objects, unknown, textureless)
    # Near the shelf's capacity (14 objects with unknown or texture-less ones) a third of the seeds draw types
    # that cannot all be placed; such a seed's scene is the first of its streams [seed], [seed, 1], ... that
    # fits, so the count stays what was asked. The default scenes keep their single stream (and their draws).
    streams = _HARD_STREAMS if unknown or textureless else 1
    for stream in range(streams):
        rng = np.random.default_rng(seed if stream == 0 else [seed, stream])
        first: list[str] = []
        if unknown or textureless:  # no draw otherwise: the default scenes keep their generator stream
            first = [str(n) for n in rng.choice(distractors, unknown, replace=False)]
            first += [str(n) for n in rng.choice(plain, textureless, replace=False)]
        for _restart in range(30):  # a greedy fill can paint itself into a corner: start over
            placements = _fill_rows(rng, n_objects, shelf, first, compact=bool(first))
            if placements is not None:
                return SceneSpec(name, tuple(placements), seed=seed)
    raise ShelfFullError(f"cannot fit {n_objects} objects on a {shelf.width_m} x {shelf.depth_m} m shelf "
                         f"(seed {seed}" + (f", {streams} draws" if streams > 1 else "") + ")")


#: Draws (generator streams) a scene with unknown or texture-less objects tries before it gives up.
_HARD_STREAMS = 6


def _fill_rows(rng: np.random.Generator, n_objects: int, shelf: ShelfGeometry, first: list[str],
               compact: bool) -> list[ObjectPlacement] | None:
    """Place n_objects greedily in the rows, the types ``first`` first; None if one does not fit.

    compact: slide each object sideways, in a drawn direction, until it nearly touches a neighbour or a wall
    (random spots alone jam the shelf at about 12 objects; the default scenes do not slide, to keep their draws).
    """
    names = sorted(n for n in OBJECT_TYPES if OBJECT_TYPES[n].size_m[2] <= shelf.height_m - 0.02)
    footprints: list[np.ndarray] = []
    placements: list[ObjectPlacement] = []
    counts: dict[str, int] = {}
    lo = np.array([_WALL_GAP_M, _WALL_GAP_M])
    hi = np.array([shelf.width_m - _WALL_GAP_M, shelf.depth_m - _WALL_GAP_M])

    def free(name: str, x: float, y: float, yaw: float) -> np.ndarray | None:
        """The grown footprint at (x, y, yaw) if the object stands inside the walls and clear of the others."""
        inner = _footprint(name, x, y, yaw, 0.0)
        if np.any(inner < lo) or np.any(inner > hi):
            return None
        fp = _footprint(name, x, y, yaw, 0.5 * _OBJECT_GAP_M)
        return None if any(_overlap(fp, other) for other in footprints) else fp

    for slot in range(n_objects):
        for _type_try in range(12):
            name = first[slot] if slot < len(first) else str(rng.choice(names))
            spot = None
            for _spot_try in range(25):
                row = int(rng.integers(0, len(_ROW_Y_M)))
                y = round(_ROW_Y_M[row] + float(rng.uniform(-0.02, 0.02)), 4)
                x = round(float(rng.uniform(0.0, shelf.width_m)), 4)
                yaw = round(float(rng.uniform(-25.0, 25.0)), 2)
                fp = free(name, x, y, yaw)
                if fp is not None:
                    spot = (x, y, yaw, fp)
                    break
            if spot is not None:
                break
        else:
            return None
        x, y, yaw, fp = spot
        if compact:
            step = _SLIDE_STEP_M if rng.random() < 0.5 else -_SLIDE_STEP_M
            while (moved := free(name, round(x + step, 4), y, yaw)) is not None:
                x, fp = round(x + step, 4), moved
            # the front and back rows move out to the walls, leaving the middle row its room
            step = -_SLIDE_STEP_M if y < _ROW_Y_M[1] - 0.02 else _SLIDE_STEP_M if y > _ROW_Y_M[1] + 0.02 else 0.0
            while step and (moved := free(name, x, round(y + step, 4), yaw)) is not None:
                y, fp = round(y + step, 4), moved
        footprints.append(fp)
        instance = counts.get(name, 0)
        counts[name] = instance + 1
        placements.append(ObjectPlacement(name, instance, x, y, yaw))
    return placements

