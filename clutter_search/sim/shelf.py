"""The fridge shelf body: collision boards plus a camera-facing visual mesh.

TinyRenderer's cost is the screen area of every triangle's bounding box, so
the visual mesh holds only the faces the camera can see, split into tiles of
``_TILE_M``: a box primitive would draw back faces and long thin triangles
whose bounding boxes cover the whole image. Panels carry a faint plastic
grain (texture repeats every ``_TEXTURE_PERIOD_M``, beyond any stereo
disparity range) so that stereo finds texture on them.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
import pybullet as p

from clutter_search.atomic_io import atomic_path
from clutter_search.interfaces import ShelfGeometry
from clutter_search.sim.objects import cache_dir

#: Thickness of the shelf's boards, metres.
BOARD_M = 0.02
#: Thickness of the fridge's outer side walls, metres.
SIDE_M = 0.04
#: Extra height of the top board above the second level, metres.
TOP_M = 0.05
_TILE_M = 0.1
_TEXTURE_PERIOD_M = 0.5
#: Distance from the compartment's back to the kitchen wall, metres.
_WALL_GAP_M = 0.6


@dataclass(frozen=True)
class _Quad:
    origin: tuple[float, float, float]
    du: tuple[float, float, float]
    dv: tuple[float, float, float]


def _panel_texture_path(name: str, mean: float, contrast: float, tint_bgr: tuple[int, int, int]) -> str:
    """A grain texture from skimage's gravel photograph, cached."""
    path = cache_dir() / "textures" / f"panel-{name}-v4.png"
    if not path.exists():
        import skimage.data

        path.parent.mkdir(parents=True, exist_ok=True)
        grain = cv2.resize(skimage.data.gravel(), (1024, 1024), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        fine = cv2.resize(skimage.data.grass(), (1024, 1024), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        g = (grain - grain.mean()) / grain.std() * 0.6 + (fine - fine.mean()) / fine.std() * 0.4
        img = np.stack([mean + contrast * g + (t - 128) * 0.2 for t in tint_bgr], axis=-1)
        # 1 mm texels, area-averaged: TinyRenderer samples nearest-neighbour (see objects.STORED_SCALE)
        img = cv2.resize(img, (512, 512), interpolation=cv2.INTER_AREA)
        with atomic_path(path) as tmp:
            if not cv2.imwrite(str(tmp), np.clip(img, 0, 255).astype(np.uint8)):
                raise OSError(f"cannot write texture {tmp}")
    return str(path)


def _tiled_mesh(quads: list[_Quad]) -> tuple[list, list, list, list]:
    """Vertices, indices, uvs, normals of quads split into tiles (shelf frame)."""
    per_period = round(_TEXTURE_PERIOD_M / _TILE_M)
    verts, idx, uvs, norms = [], [], [], []
    for q in quads:
        o, du, dv = (np.asarray(a, float) for a in (q.origin, q.du, q.dv))
        lu, lv = np.linalg.norm(du), np.linalg.norm(dv)
        n = np.cross(du, dv)
        n /= np.linalg.norm(n)
        cuts_u = [*np.arange(0.0, lu - 1e-9, _TILE_M), lu]
        cuts_v = [*np.arange(0.0, lv - 1e-9, _TILE_M), lv]
        for i in range(len(cuts_u) - 1):
            for j in range(len(cuts_v) - 1):
                base = len(verts)
                # metric uv, restarting every texture period so no tile spans a seam
                u0, v0 = (i % per_period) * _TILE_M, (j % per_period) * _TILE_M
                for a, b in ((i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)):
                    verts.append((o + cuts_u[a] / lu * du + cuts_v[b] / lv * dv).tolist())
                    uu = u0 + cuts_u[a] - cuts_u[i]
                    vv = v0 + cuts_v[b] - cuts_v[j]
                    uvs.append([uu / _TEXTURE_PERIOD_M, vv / _TEXTURE_PERIOD_M])
                    norms.append(n.tolist())
                idx += [base, base + 1, base + 2, base, base + 2, base + 3]
    return verts, idx, uvs, norms


def shelf_quads(shelf: ShelfGeometry, floor_height_m: float) -> tuple[list[_Quad], list[_Quad]]:
    """Camera-facing faces: (fridge faces, room faces), shelf frame, counter-clockwise from the front."""
    w, d, h, t, s = shelf.width_m, shelf.depth_m, shelf.height_m, BOARD_M, SIDE_M
    top = 2 * (h + t) + TOP_M - t
    fridge: list[_Quad] = []
    for level in range(2):
        z0 = level * (h + t)
        fridge += [
            _Quad((0, 0, z0), (w, 0, 0), (0, d, 0)),  # floor
            _Quad((0, d, z0), (w, 0, 0), (0, 0, h)),  # back
            _Quad((0, 0, z0), (0, d, 0), (0, 0, h)),  # left wall, faces +x
            _Quad((w, d, z0), (0, -d, 0), (0, 0, h)),  # right wall, faces -x
            _Quad((0, d, z0 + h), (w, 0, 0), (0, -d, 0)),  # ceiling, faces -z
            _Quad((-s, 0, z0), (s, 0, 0), (0, 0, h)),  # front edges of the side walls
            _Quad((w, 0, z0), (s, 0, 0), (0, 0, h)),
        ]
        if level == 1:
            fridge.append(_Quad((-s, 0, z0 - t), (w + 2 * s, 0, 0), (0, 0, t)))  # board edge
    fridge.append(_Quad((-s, 0, -floor_height_m), (w + 2 * s, 0, 0), (0, 0, floor_height_m)))  # door frame below
    fridge.append(_Quad((-s, 0, top - TOP_M), (w + 2 * s, 0, 0), (0, 0, TOP_M + t)))  # top board edge
    # the room: kitchen wall behind and floor beside the fridge, leaving out what the fridge hides
    wy = d + _WALL_GAP_M
    g = -floor_height_m
    room = [
        _Quad((-2.0, wy, g), (2.0 - s, 0, 0), (0, 0, 2.5)),
        _Quad((w + s, wy, g), (2.0, 0, 0), (0, 0, 2.5)),
        _Quad((-s, wy, top + t), (w + 2 * s, 0, 0), (0, 0, 2.5 + g - top - t)),
        _Quad((-2.0, -0.4, g), (2.0 - s, 0, 0), (0, wy + 0.4, 0)),
        _Quad((w + s, -0.4, g), (2.0, 0, 0), (0, wy + 0.4, 0)),
    ]
    return fridge, room


@functools.lru_cache(maxsize=8)
def _panel_meshes(shelf: ShelfGeometry, floor_height_m: float) -> tuple[tuple[list, list, list, list], ...]:
    """The fridge's and the room's tiled meshes as the lists createVisualShape takes, made once per process.

    The same list objects every time, and never changed: pybullet's createVisualShape keeps a reference to
    every list it is given (about 4.4 MB for these two meshes), so fresh lists for every world would grow a
    long-running process by that much per episode (docs/decisions.md).
    """
    return tuple(_tiled_mesh(quads) for quads in shelf_quads(shelf, floor_height_m))


def build_shelf(client: int, shelf: ShelfGeometry, shelf2world: np.ndarray, floor_height_m: float) -> list[int]:
    """Create the shelf's bodies (static); returns their pybullet ids."""
    w, d, h, t, s = shelf.width_m, shelf.depth_m, shelf.height_m, BOARD_M, SIDE_M
    ids = []
    # collision: boards, walls, the fridge block below, the ground
    boxes = [((-3.0, -3.0, -floor_height_m - 0.05), (3.6, 3.0, -floor_height_m)),
             ((-s, 0, -floor_height_m), (w + s, d + t, -t))]
    for level in range(2):
        z0 = level * (h + t)
        boxes += [
            ((-s, 0, z0 - t), (w + s, d + t, z0)),
            ((0, d, z0), (w, d + t, z0 + h)),
            ((-s, 0, z0), (0, d + t, z0 + h)),
            ((w, 0, z0), (w + s, d + t, z0 + h)),
        ]
    top = 2 * (h + t)
    boxes.append(((-s, 0, top - t), (w + s, d + t, top + TOP_M)))
    shapes, positions = [], []
    for lo, hi in boxes:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        shapes.append((0.5 * (hi - lo)).tolist())
        positions.append((0.5 * (lo + hi)).tolist())
    col = p.createCollisionShapeArray(
        [p.GEOM_BOX] * len(shapes), halfExtents=shapes, collisionFramePositions=positions, physicsClientId=client
    )
    fridge, room = _panel_meshes(shelf, floor_height_m)
    base = shelf2world[:3, 3].tolist()
    for mesh, tex_args, with_col in (
        (fridge, ("fridge", 215.0, 9.0, (132, 130, 128)), True),
        (room, ("room", 150.0, 30.0, (110, 128, 145)), False),
    ):
        verts, idx, uvs, norms = mesh
        vis = p.createVisualShape(p.GEOM_MESH, vertices=verts, indices=idx, uvs=uvs, normals=norms,
                                  physicsClientId=client)
        body = p.createMultiBody(0, col if with_col else -1, vis, basePosition=base, physicsClientId=client)
        tex = p.loadTexture(_panel_texture_path(*tex_args), physicsClientId=client)
        p.changeVisualShape(body, -1, textureUniqueId=tex, physicsClientId=client)
        if with_col:
            p.changeDynamics(body, -1, lateralFriction=0.6, physicsClientId=client)
        ids.append(body)
    return ids
