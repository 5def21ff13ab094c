"""The simulated objects' looks: texture atlases of the object set (:mod:`clutter_search.sim.object_set`).

Each type is a box or an upright cylinder. A printed type's look is a texture
atlas built deterministically from a real photograph bundled with
scikit-image plus label-like text (brand, product line, ingredient lines, a
barcode), so every side is distinctive and rich in SURF/SIFT features; a
distractor that shares artwork with a known pack gets that pack's region
pasted in. A texture-less type is its one colour with a faint paper or
plastic grain (for stereo, far below a feature detector's threshold) and a
faint seam. Atlases are generated at first use into a cache directory keyed
by a content hash (see :func:`texture_path`); nothing generated is committed.

Atlas layout (pixels; ``rho`` texels per metre, width W, depth D, height H):
boxes ``[front | right | back | left]`` in a row of height H, then
``[top | bottom]`` below (height D); cylinders a side strip of width
pi*diameter and height H, then two caps (diameter x diameter) below.
"front" faces the camera at yaw 0 (shelf -y); see :mod:`clutter_search.sim.meshes`.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import zlib
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from clutter_search.atomic_io import atomic_path
from clutter_search.sim.object_set import (  # noqa: F401 (the object set's names, where they always were)
    ALL_TYPES,
    DATABASE_TYPES,
    DISTRACTOR_TYPES,
    OBJECT_TYPES,
    TEXTURELESS_TYPES,
    ObjectType,
    object_type,
)

logger = logging.getLogger(__name__)

#: Texels per metre of surface in the artwork (0.5 mm per texel).
TEXELS_PER_M = 2000.0
#: The stored atlas is the artwork area-averaged by this factor (1 mm texels).
#: TinyRenderer samples textures nearest-neighbour without mipmaps, so the
#: texture must already be low-passed to about the pixel footprint at the
#: working distance (0.7-1.2 mm at 0.6-1 m) or the two views alias differently.
STORED_SCALE = 0.5
#: Bump when the texture generator changes, so cached atlases are rebuilt.
_TEXTURE_VERSION = 6


# --------------------------------------------------------------------------
# Textures
# --------------------------------------------------------------------------


def cache_dir() -> Path:
    """Directory for generated simulation assets (``$CLUTTER_SEARCH_CACHE/sim``
    or ``~/.cache/clutter-search/sim``)."""
    root = os.environ.get("CLUTTER_SEARCH_CACHE")
    base = Path(root) if root else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "clutter-search"
    return base / "sim"


def atlas_layout(obj: ObjectType) -> dict[str, tuple[int, int, int, int]]:
    """Atlas tiles per face: name -> (x0, y0, width, height) in texels."""
    w, d, h = (round(s * TEXELS_PER_M) for s in obj.size_m)
    if obj.shape == "box":
        return {
            "front": (0, 0, w, h),
            "right": (w, 0, d, h),
            "back": (w + d, 0, w, h),
            "left": (2 * w + d, 0, d, h),
            "top": (0, h, w, d),
            "bottom": (w, h, w, d),
        }
    circ = round(math.pi * obj.size_m[0] * TEXELS_PER_M)
    return {"side": (0, 0, circ, h), "top": (0, h, w, w), "bottom": (w, h, w, w)}


def atlas_size(obj: ObjectType) -> tuple[int, int]:
    """(width, height) of the atlas in texels."""
    tiles = atlas_layout(obj).values()
    return max(x + w for x, _, w, _ in tiles), max(y + h for _, y, _, h in tiles)


@lru_cache(maxsize=None)
def _photo(name: str) -> np.ndarray:
    """A scikit-image bundled photograph as HxWx3 uint8 BGR (offline)."""
    import skimage.data

    img = getattr(skimage.data, name)()
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGR)
    else:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    return np.ascontiguousarray(img)


def _texture_key(obj: ObjectType) -> str:
    fields = (_TEXTURE_VERSION, TEXELS_PER_M, STORED_SCALE, obj.name, obj.shape, obj.size_m, obj.photo, obj.label,
              obj.color_bgr)
    # the printed groceries keep the keys they had before the object set grew (their caches stay valid)
    if obj.textureless:
        fields += ("textureless", _PLAIN_VERSION)
    if obj.shares is not None:
        fields += (obj.shares, _texture_key(object_type(obj.shares.source)))
    return hashlib.sha256(repr(fields).encode()).hexdigest()[:16]


def texture_path(obj: ObjectType) -> Path:
    """Path of the type's atlas PNG, generating it into the cache if missing."""
    path = cache_dir() / "textures" / f"{obj.name}-{_texture_key(obj)}.png"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        atlas = stored_atlas(obj)
        # processes that start at once generate the same texture: each writes its own temporary
        with atomic_path(path) as tmp:
            if not cv2.imwrite(str(tmp), atlas):
                raise OSError(f"cannot write texture {tmp}")
        logger.debug("generated texture %s (%dx%d)", path, atlas.shape[1], atlas.shape[0])
    return path


def stored_atlas(obj: ObjectType) -> np.ndarray:
    """The atlas as rendered: :func:`make_atlas` area-averaged by STORED_SCALE (BGR uint8)."""
    atlas = make_atlas(obj)
    size = (max(1, round(atlas.shape[1] * STORED_SCALE)), max(1, round(atlas.shape[0] * STORED_SCALE)))
    return cv2.resize(atlas, size, interpolation=cv2.INTER_AREA)


def make_atlas(obj: ObjectType) -> np.ndarray:
    """Render the texture atlas of ``obj``: HxWx3 uint8 BGR, deterministic."""
    rng = np.random.default_rng(zlib.crc32(obj.name.encode()))
    if obj.textureless:
        return _plain_atlas(obj, rng)
    aw, ah = atlas_size(obj)
    atlas = np.zeros((ah, aw, 3), np.uint8)
    faces = list(atlas_layout(obj).items())
    for index, (face, (x0, y0, w, h)) in enumerate(faces):
        atlas[y0 : y0 + h, x0 : x0 + w] = _face_texture(obj, face, index, w, h, rng)
    if obj.shares is not None:
        _paste_shared(atlas, obj)
    return atlas


def _paste_shared(atlas: np.ndarray, obj: ObjectType) -> None:
    """Copy the shared region of the known type's faces onto the same faces of ``obj``'s atlas (in place)."""
    shared = obj.shares
    source = object_type(shared.source)
    source_atlas = make_atlas(source)
    source_tiles, tiles = atlas_layout(source), atlas_layout(obj)
    fx0, fy0, fx1, fy1 = shared.region
    for face in shared.faces:
        sx, sy, sw, sh = source_tiles[face]
        x, y, w, h = tiles[face]
        patch = source_atlas[sy + round(fy0 * sh): sy + round(fy1 * sh), sx + round(fx0 * sw): sx + round(fx1 * sw)]
        x0, y0 = x + round(fx0 * w), y + round(fy0 * h)
        x1, y1 = x + round(fx1 * w), y + round(fy1 * h)
        atlas[y0:y1, x0:x1] = cv2.resize(patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)


#: Bump when the texture-less generator changes (part of those types' texture keys only).
_PLAIN_VERSION = 1
#: Standard deviation of a texture-less surface's grain, grey levels: paper or plastic fibre that stereo can
#: match at the pixel scale, far below what SURF or SIFT keep as a keypoint.
_PLAIN_GRAIN = 2.5
#: How much darker a texture-less pack's seam (glue flap, lid rim, mould line) is than its surface.
_SEAM_DARKEN = 0.9


def _plain_atlas(obj: ObjectType, rng: np.random.Generator) -> np.ndarray:
    """A texture-less type's atlas: its colour, a faint grain and one faint seam per side face."""
    aw, ah = atlas_size(obj)
    grain = cv2.GaussianBlur(rng.normal(0.0, 1.0, (ah, aw)).astype(np.float32), (0, 0), 1.5)
    grain *= _PLAIN_GRAIN / max(float(grain.std()), 1e-6)
    atlas = np.array(obj.color_bgr, np.float32) + grain[..., None]
    seam = max(2, round(0.002 * TEXELS_PER_M))  # 2 mm
    for face, (x0, y0, w, h) in atlas_layout(obj).items():
        if face in ("top", "bottom"):
            continue
        tile = atlas[y0 : y0 + h, x0 : x0 + w]
        if face == "back" or face == "side":  # the glue flap of a carton or bag, a jar's mould line
            tile[:, w // 2 : w // 2 + seam] *= _SEAM_DARKEN
        else:  # the lid's rim or a fold, round the pack
            tile[h // 8 : h // 8 + seam] *= _SEAM_DARKEN
        if face == "side":
            tile[h // 8 : h // 8 + seam] *= _SEAM_DARKEN
    return np.clip(np.round(atlas), 0, 255).astype(np.uint8)


def _photo_crop(obj: ObjectType, w: int, h: int, rng: np.random.Generator) -> np.ndarray:
    """A random crop of the type's photograph resized to w x h."""
    img = _photo(obj.photo)
    ih, iw = img.shape[:2]
    scale = rng.uniform(0.45, 0.9)
    aspect = w / h
    ch = int(min(ih, iw / aspect) * scale)
    cw = max(8, int(ch * aspect))
    ch = max(8, ch)
    cx = int(rng.integers(0, max(1, iw - cw + 1)))
    cy = int(rng.integers(0, max(1, ih - ch + 1)))
    crop = img[cy : cy + ch, cx : cx + cw]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    crop = cv2.resize(crop, (w, h), interpolation=cv2.INTER_AREA if cw > w else cv2.INTER_LINEAR)
    # local contrast (CLAHE on lightness): printed artwork is crisper than the photos
    lab = cv2.cvtColor(crop, cv2.COLOR_BGR2LAB)
    tiles = (max(1, w // 64), max(1, h // 64))
    lab[..., 0] = cv2.createCLAHE(clipLimit=3.0, tileGridSize=tiles).apply(np.ascontiguousarray(lab[..., 0]))
    return cv2.cvtColor(lab, cv2.COLOR_LAB2BGR)


_WORDS = (
    "NATURAL SWEET FRESH ORGANIC SINCE 1923 PREMIUM QUALITY NET WT ENERGY KCAL FAT SUGAR SALT "
    "PROTEIN FIBRE VITAMIN CALCIUM BEST BEFORE KEEP REFRIGERATED SHAKE WELL PRODUCT OF SWEDEN "
    "JAPAN SENDAI INGREDIENTS MILK WATER CORN WHEAT COCOA BUTTER EGG SOY LEMON APPLE BERRY"
).split()


def _put_text_fit(img: np.ndarray, text: str, box: tuple[int, int, int, int], color, thickness_scale=1.0) -> None:
    """Write ``text`` as large as fits in box (x, y, w, h)."""
    x, y, w, h = box
    font = cv2.FONT_HERSHEY_DUPLEX
    (tw, th), base = cv2.getTextSize(text, font, 1.0, 1)
    scale = max(0.2, min(w / max(tw, 1), h / max(th + base, 1)) * 0.92)
    thick = max(1, int(round(scale * 2.2 * thickness_scale)))
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    org = (x + (w - tw) // 2, y + (h + th) // 2)
    cv2.putText(img, text, org, font, scale, color, thick, cv2.LINE_AA)


def _text_lines(img: np.ndarray, box: tuple[int, int, int, int], rng: np.random.Generator, color) -> None:
    """Fill box with small ingredient-like text lines."""
    x, y, w, h = box
    panel = np.ascontiguousarray(img[y : y + h, x : x + w])
    line_h = max(10, int(rng.integers(14, 26)))
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = line_h / 30.0
    for row in range(line_h, h, int(line_h * 1.35)):
        words = " ".join(rng.choice(_WORDS, size=12))
        cv2.putText(panel, words, (4, row), font, scale, color, max(1, int(scale * 2)), cv2.LINE_AA)
    img[y : y + h, x : x + w] = panel


def _barcode(img: np.ndarray, box: tuple[int, int, int, int], rng: np.random.Generator) -> None:
    x, y, w, h = box
    img[y : y + h, x : x + w] = 255
    cx = x + 4
    while cx < x + w - 6:
        bw = int(rng.integers(1, 5))
        if rng.random() < 0.55:
            img[y + 3 : y + h - 12, cx : cx + bw] = 0
        cx += bw
    digits = "".join(str(int(d)) for d in rng.integers(0, 10, 13))
    _put_text_fit(img, digits, (x + 2, y + h - 12, w - 4, 11), (0, 0, 0))


_GLYPHS = "ABCDEFGHKMNPRSTWXYZ0123456789%&#@*+"


def _scatter_glyphs(img: np.ndarray, rng: np.random.Generator, density_per_mpx: float = 260.0) -> None:
    """Small printed marks (letters, digits, dots) over the artwork: the fine
    print that gives real packages their keypoints."""
    h, w = img.shape[:2]
    for _ in range(int(density_per_mpx * w * h / 1e6) + 1):
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        size = float(rng.uniform(14, 34))
        light = bool(rng.random() < 0.5)
        fg = (250, 250, 245) if light else (15, 15, 20)
        if rng.random() < 0.25:
            cv2.circle(img, (x, y), int(size * 0.3), fg, -1, cv2.LINE_AA)
        else:
            glyph = str(rng.choice(list(_GLYPHS)))
            cv2.putText(img, glyph, (x, y), cv2.FONT_HERSHEY_SIMPLEX, size / 30.0, fg, max(1, int(size / 12)),
                        cv2.LINE_AA)


def _face_texture(obj: ObjectType, face: str, index: int, w: int, h: int, rng: np.random.Generator) -> np.ndarray:
    """Artwork for one face/tile: photo crop, fine print, colour bands, label text."""
    base = _photo_crop(obj, w, h, rng).astype(np.float32)
    color = np.array(obj.color_bgr, np.float32)
    tint = rng.uniform(0.15, 0.3)
    img = np.clip(base * (1 - tint) + color * tint, 0, 255).astype(np.uint8)
    if face not in ("top", "bottom"):
        _scatter_glyphs(img, rng)
    dark = tuple(int(c * 0.35) for c in obj.color_bgr)
    light = (245, 245, 240)
    # Colour band along top and bottom of side faces, the package's trade dress.
    band = max(4, h // 9)
    if face in ("front", "back", "side"):
        img[:band] = obj.color_bgr
        img[h - band :] = obj.color_bgr
        if face == "side":
            # two labels around the cylinder so every viewing angle sees text
            for k in range(2):
                px = int(w * (0.05 + 0.5 * k))
                pw = int(w * 0.32)
                panel_y, panel_h = int(h * 0.3), int(h * 0.34)
                img[panel_y : panel_y + panel_h, px : px + pw] = light
                _put_text_fit(img, obj.label, (px, panel_y, pw, panel_h // 2), dark)
                _text_lines(img, (px, panel_y + panel_h // 2, pw, panel_h // 2), rng, (30, 30, 30))
            bx = int(w * 0.40)
            _barcode(img, (bx, int(h * 0.7), max(30, int(w * 0.09)), max(24, int(h * 0.14))), rng)
        else:
            panel_y, panel_h = int(h * 0.18), int(h * 0.28)
            cv2.rectangle(img, (w // 12, panel_y), (w - w // 12, panel_y + panel_h), light, -1)
            cv2.rectangle(img, (w // 12, panel_y), (w - w // 12, panel_y + panel_h), dark, max(2, w // 80))
            _put_text_fit(img, obj.label, (w // 12 + 4, panel_y + 2, w - w // 6 - 8, panel_h - 4), dark)
            sub = " ".join(rng.choice(_WORDS, size=2))
            _put_text_fit(img, sub, (w // 8, h - band - h // 8, w - w // 4, h // 10), light, 1.2)
            if face == "back":
                img[int(h * 0.5) : int(h * 0.8), w // 10 : w - w // 10] = light
                _text_lines(img, (w // 10, int(h * 0.5), w - w // 5, int(h * 0.3)), rng, (20, 20, 20))
    elif face in ("left", "right"):
        ph, py = int(h * 0.45), int(h * 0.1)
        img[py : py + ph, 4 : w - 4] = 240
        _put_text_fit(img, obj.label, (4, py, w - 8, max(10, ph // 5)), dark)
        _text_lines(img, (4, py + ph // 5, w - 8, ph * 4 // 5), rng, (20, 20, 20))
        bh = max(20, int(h * 0.12))
        _barcode(img, (4, int(h * 0.62), w - 8, min(bh, int(h * 0.3))), rng)
    else:  # top, bottom
        _put_text_fit(img, obj.label, (w // 10, h // 4, w * 8 // 10, h // 2), light, 1.3)
    return img
