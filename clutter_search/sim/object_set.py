"""The simulated object set: every object type, with its real size, its look and its place in the world.

Three groups, kept apart because they play different parts:

- :data:`OBJECT_TYPES`, the textured groceries: richly printed packs, all in
  the shipped database, and the only types the default random scenes draw
  from (their draws must not change: sweeps, benchmarks and tests name scenes
  by seed).
- :data:`TEXTURELESS_TYPES`: plain one-colour packs with no print (a white
  yogurt tub, an egg carton, a paper bag, an unlabelled jar). They are in the
  shipped database, marked texture-less, with a silhouette per view instead
  of features to match (:mod:`clutter_search.objectdb`).
- :data:`DISTRACTOR_TYPES`: things the shipped database does not know, some
  made to be taken for known ones: another brand in a known pack's colour
  bands, a box that carries a corner of a known pack's label, a variant that
  shares half its face with a known pack, a can of the soda can's size.

:func:`object_type` finds a type of any group by name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class SharedArtwork:
    """A region of a known type's face artwork printed on a distractor's face at the same place.

    Region corners are fractions of the face, (x0, y0, x1, y1) with x right
    and y down, 0..1; the known face's region is resized to the
    distractor's when the faces differ in size.
    """

    #: The known type whose artwork is copied (a name of :data:`OBJECT_TYPES`).
    source: str
    #: The faces (atlas tile names, e.g. "front", "back", "side") that carry the copy, on both types.
    faces: tuple[str, ...]
    #: (x0, y0, x1, y1), fractions of the face.
    region: tuple[float, float, float, float]


@dataclass(frozen=True)
class ObjectType:
    """One kind of grocery item.

    size_m: (width, depth, height) in metres along the object's x, y, z;
    for cylinders (diameter, diameter, height). glossy: plastic wrap or
    glass that washes out at the mirror angle (see glossy.py). photo: name of
    a scikit-image bundled image (``skimage.data.<photo>()``) used as artwork
    (unused by texture-less types). label: the brand text printed on the
    front and back. color_bgr: the package's dominant print colour, or the
    whole surface's colour of a texture-less type. mass_kg: for the physics.
    textureless: plain colour with a faint seam and no print (see
    objects.py). shares: a known pack's artwork printed on this one.
    """

    name: str
    shape: str
    size_m: tuple[float, float, float]
    glossy: bool
    photo: str
    label: str
    color_bgr: tuple[int, int, int]
    mass_kg: float = 0.3
    textureless: bool = False
    shares: SharedArtwork | None = None

    def __post_init__(self) -> None:
        if self.shape not in ("box", "cylinder"):
            raise ValueError(f"ObjectType {self.name!r}: shape must be 'box' or 'cylinder', got {self.shape!r}")
        if len(self.size_m) != 3 or min(self.size_m) <= 0:
            raise ValueError(f"ObjectType {self.name!r}: size_m must be three positive metres, got {self.size_m!r}")
        if self.shape == "cylinder" and self.size_m[0] != self.size_m[1]:
            raise ValueError(f"ObjectType {self.name!r}: a cylinder's size_m is (diameter, diameter, height)")
        if self.textureless and self.shares is not None:
            raise ValueError(f"ObjectType {self.name!r}: a texture-less type carries no shared artwork")

    @property
    def footprint_radius_m(self) -> float:
        """Radius of the circle around the footprint (for spacing objects)."""
        return 0.5 * math.hypot(self.size_m[0], self.size_m[1])


def _t(name, shape, size, glossy, photo, label, color, mass, **extra):
    return ObjectType(name, shape, size, glossy, photo, label, color, mass, **extra)


def _plain(name, shape, size, color, mass):
    return ObjectType(name, shape, size, False, "", "", color, mass, textureless=True)


def _by_name(*types: ObjectType) -> dict[str, ObjectType]:
    return {t.name: t for t in types}


#: The textured groceries, by name: the default random scenes' pool. Sizes are those of real packages.
OBJECT_TYPES: dict[str, ObjectType] = _by_name(
    _t("tea_box", "box", (0.125, 0.065, 0.078), False, "coffee", "GREEN TEA", (40, 120, 30), 0.10),
    _t("cereal_box", "box", (0.190, 0.070, 0.270), False, "astronaut", "CRUNCHY", (20, 60, 200), 0.40),
    _t("juice_carton", "box", (0.095, 0.065, 0.195), False, "chelsea", "ORANGE", (0, 140, 250), 1.05),
    _t("milk_carton", "box", (0.070, 0.070, 0.235), False, "moon", "MILK", (200, 90, 20), 1.05),
    _t("butter_box", "box", (0.120, 0.065, 0.058), False, "brick", "BUTTER", (40, 200, 230), 0.25),
    _t("cheese_pack", "box", (0.130, 0.090, 0.045), True, "immunohistochemistry", "CHEDDAR", (0, 180, 255), 0.20),
    _t("cookie_box", "box", (0.160, 0.055, 0.110), True, "retina", "COOKIES", (30, 30, 160), 0.25),
    _t("cream_carton", "box", (0.060, 0.060, 0.120), False, "camera", "CREAM", (150, 60, 120), 0.25),
    _t("soda_can", "cylinder", (0.066, 0.066, 0.122), False, "rocket", "FIZZ", (30, 30, 220), 0.35),
    _t("coffee_can", "cylinder", (0.100, 0.100, 0.140), False, "hubble_deep_field", "ROAST", (20, 40, 90), 0.45),
    _t("water_bottle", "cylinder", (0.070, 0.070, 0.230), True, "grass", "SPRING", (200, 150, 40), 0.55),
    _t("ketchup_bottle", "cylinder", (0.065, 0.065, 0.190), True, "coins", "KETCHUP", (20, 20, 190), 0.50),
    _t("jam_jar", "cylinder", (0.075, 0.075, 0.100), True, "gravel", "BERRY JAM", (60, 20, 140), 0.40),
    _t("yogurt_cup", "cylinder", (0.075, 0.075, 0.090), False, "colorwheel", "YOGURT", (180, 180, 30), 0.15),
)

#: Plain one-colour packs (no print), by name; in the shipped database as texture-less entries.
#: Sizes of real packs: a 500 g yogurt tub, a six-egg carton, a small kraft bag standing folded, a 370 ml jar.
TEXTURELESS_TYPES: dict[str, ObjectType] = _by_name(
    _plain("plain_yogurt_tub", "cylinder", (0.095, 0.095, 0.085), (236, 240, 240), 0.50),
    _plain("egg_carton", "box", (0.155, 0.105, 0.070), (150, 172, 182), 0.40),
    _plain("paper_bag", "box", (0.130, 0.080, 0.200), (92, 138, 182), 0.30),
    _plain("plain_jar", "cylinder", (0.080, 0.080, 0.120), (52, 112, 170), 0.45),
)

#: Types the shipped database does not know, by name; the first four are made to be taken for known packs.
DISTRACTOR_TYPES: dict[str, ObjectType] = _by_name(
    # another brand in the juice carton's size and orange colour bands
    _t("sunny_juice", "box", (0.090, 0.060, 0.200), False, "cat", "SUNNY", (0, 140, 250), 1.00),
    # a slices pack whose front and back carry the top-left corner of the cheese pack's label
    _t("cheddar_slices", "box", (0.140, 0.080, 0.040), False, "page", "SLICES", (160, 90, 30), 0.20,
       shares=SharedArtwork("cheese_pack", ("front", "back"), (0.0, 0.0, 0.5, 0.6))),
    # a variant of the cereal box: the left half of its front and back is the cereal box's
    _t("cereal_honey", "box", (0.190, 0.070, 0.270), False, "clock", "HONEY", (20, 60, 200), 0.40,
       shares=SharedArtwork("cereal_box", ("front", "back"), (0.0, 0.0, 0.5, 1.0))),
    # a can of the soda can's size in another red
    _t("cola_can", "cylinder", (0.066, 0.066, 0.122), False, "text", "COLA", (20, 20, 150), 0.35),
    _t("crackers_box", "box", (0.210, 0.050, 0.150), False, "horse", "CRACKERS", (30, 160, 200), 0.30),
    _t("tuna_tin", "cylinder", (0.085, 0.085, 0.040), False, "microaneurysms", "TUNA", (160, 120, 20), 0.20),
)

#: Every type, by name (no name is in two groups).
ALL_TYPES: dict[str, ObjectType] = {**OBJECT_TYPES, **TEXTURELESS_TYPES, **DISTRACTOR_TYPES}
#: The types `clutter-search db build-sim` puts in the shipped database, in its order.
DATABASE_TYPES: dict[str, ObjectType] = {**OBJECT_TYPES, **TEXTURELESS_TYPES}

if len(ALL_TYPES) != len(OBJECT_TYPES) + len(TEXTURELESS_TYPES) + len(DISTRACTOR_TYPES):
    raise RuntimeError("an object type name is in two groups of the object set")


def object_type(name: str) -> ObjectType:
    """The type called ``name`` (of any group); ValueError listing the valid names otherwise."""
    try:
        return ALL_TYPES[name]
    except KeyError:
        raise ValueError(f"unknown object type {name!r}; valid: {', '.join(sorted(ALL_TYPES))}") from None
