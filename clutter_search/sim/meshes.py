"""Textured triangle meshes of the object types, in the object frame.

Object frame: origin at the centre of the bounding box, z up; at yaw 0 the
"front" face (or the first label of a cylinder) looks toward -y, i.e. out of
the shelf toward the camera. Texture coordinates index the atlas of
:mod:`clutter_search.sim.objects` (u right, v up, OpenGL convention).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from clutter_search.sim.objects import ObjectType, atlas_layout, atlas_size

#: Facets around a cylinder (the visual mesh and the silhouette use the same).
CYLINDER_SEGMENTS = 48
#: Angle (rad, about z from +x) of the cylinder texture's u = 0 seam: puts the
#: centre of the first label (u ~ 0.21) at the front (-y) at yaw 0.
_CYLINDER_SEAM_RAD = -math.pi / 2 - 0.21 * 2 * math.pi


@dataclass(frozen=True)
class Mesh:
    """vertices: Nx3 float64 metres (object frame); normals: Nx3 unit;
    uvs: Nx2 atlas coordinates in [0, 1]; indices: Mx3 int triangles
    (counter-clockwise seen from outside)."""

    vertices: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    indices: np.ndarray


def _uv(tile: tuple[int, int, int, int], fu: np.ndarray, fv: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Atlas uv of fractional tile coordinates (fu right, fv up, in [0, 1])."""
    x0, y0, w, h = tile
    aw, ah = size
    u = (x0 + fu * w) / aw
    v = 1.0 - (y0 + (1.0 - fv) * h) / ah
    return np.stack([u, v], axis=-1)


def box_mesh(obj: ObjectType) -> Mesh:
    """Six textured quads with hard normals."""
    hw, hd, hh = (0.5 * s for s in obj.size_m)
    tiles = atlas_layout(obj)
    size = atlas_size(obj)
    # per face: (tile, normal, origin corner = texture's bottom-left, u-axis, v-axis) in metres
    faces = {
        "front": ((0, -1, 0), (-hw, -hd, -hh), (2 * hw, 0, 0), (0, 0, 2 * hh)),
        "right": ((1, 0, 0), (hw, -hd, -hh), (0, 2 * hd, 0), (0, 0, 2 * hh)),
        "back": ((0, 1, 0), (hw, hd, -hh), (-2 * hw, 0, 0), (0, 0, 2 * hh)),
        "left": ((-1, 0, 0), (-hw, hd, -hh), (0, -2 * hd, 0), (0, 0, 2 * hh)),
        "top": ((0, 0, 1), (-hw, -hd, hh), (2 * hw, 0, 0), (0, 2 * hd, 0)),
        "bottom": ((0, 0, -1), (-hw, hd, -hh), (2 * hw, 0, 0), (0, -2 * hd, 0)),
    }
    verts, norms, uvs, idx = [], [], [], []
    for name, (n, o, du, dv) in faces.items():
        o, du, dv = np.array(o, float), np.array(du, float), np.array(dv, float)
        fu = np.array([0.0, 1.0, 1.0, 0.0])
        fv = np.array([0.0, 0.0, 1.0, 1.0])
        base = len(verts) * 4
        verts.append(o + fu[:, None] * du + fv[:, None] * dv)
        norms.append(np.tile(np.array(n, float), (4, 1)))
        uvs.append(_uv(tiles[name], fu, fv, size))
        idx.append(np.array([[0, 1, 2], [0, 2, 3]]) + base)
    return Mesh(np.concatenate(verts), np.concatenate(norms), np.concatenate(uvs), np.concatenate(idx))


def cylinder_mesh(obj: ObjectType, segments: int = CYLINDER_SEGMENTS) -> Mesh:
    """An upright cylinder: smooth side strip and two flat caps."""
    r = 0.5 * obj.size_m[0]
    hh = 0.5 * obj.size_m[2]
    tiles = atlas_layout(obj)
    size = atlas_size(obj)
    frac = np.arange(segments + 1) / segments
    theta = _CYLINDER_SEAM_RAD + 2 * math.pi * frac
    ring = np.stack([r * np.cos(theta), r * np.sin(theta)], axis=1)
    normal = np.stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)], axis=1)
    bottom = np.column_stack([ring, np.full(len(ring), -hh)])
    top = np.column_stack([ring, np.full(len(ring), hh)])
    verts = [bottom, top]
    norms = [normal, normal]
    uvs = [_uv(tiles["side"], frac, np.zeros_like(frac), size), _uv(tiles["side"], frac, np.ones_like(frac), size)]
    n1 = segments + 1
    i = np.arange(segments)
    idx = [np.stack([i, i + 1, n1 + i + 1], 1), np.stack([i, n1 + i + 1, n1 + i], 1)]
    base = 2 * n1
    for cap, z, sign in (("top", hh, 1.0), ("bottom", -hh, -1.0)):
        c = np.cos(theta[:-1]) * 0.5
        s = np.sin(theta[:-1]) * 0.5
        pts = np.column_stack([r * 2 * c, r * 2 * s, np.full(segments, z)])
        center = np.array([[0.0, 0.0, z]])
        verts.append(np.vstack([center, pts]))
        norms.append(np.tile([0.0, 0.0, sign], (segments + 1, 1)))
        fu = np.concatenate([[0.5], 0.5 + c])
        fv = np.concatenate([[0.5], 0.5 + sign * s])
        uvs.append(_uv(tiles[cap], fu, fv, size))
        j = np.arange(segments)
        tri = np.stack([np.zeros(segments, int), 1 + j, 1 + (j + 1) % segments], 1)
        if sign < 0:
            tri = tri[:, [0, 2, 1]]
        idx.append(tri + base)
        base += segments + 1
    return Mesh(np.concatenate(verts), np.concatenate(norms), np.concatenate(uvs), np.concatenate(idx))


def object_mesh(obj: ObjectType) -> Mesh:
    """The visual mesh of ``obj`` (box or cylinder)."""
    return box_mesh(obj) if obj.shape == "box" else cylinder_mesh(obj)


@functools.lru_cache(maxsize=64)
def _mesh_lists(obj: ObjectType) -> dict[str, list]:
    """``obj``'s visual mesh as the lists createVisualShape takes, made once per process and never changed.

    pybullet keeps a reference to every list createVisualShape is given; the same lists for every world keep
    a long-running process from growing (as ``shelf._panel_meshes``).
    """
    mesh = object_mesh(obj)
    return {"vertices": mesh.vertices.tolist(), "indices": mesh.indices.reshape(-1).tolist(),
            "uvs": mesh.uvs.tolist(), "normals": mesh.normals.tolist()}


def create_textured_visual(client: int, obj: ObjectType) -> tuple[int, int]:
    """pybullet visual shape of ``obj`` and its loaded texture: (visual id, texture id)."""
    import pybullet as p

    from clutter_search.sim.objects import texture_path

    vis = p.createVisualShape(p.GEOM_MESH, physicsClientId=client, **_mesh_lists(obj))
    return vis, p.loadTexture(str(texture_path(obj)), physicsClientId=client)


def hull_points(obj: ObjectType) -> np.ndarray:
    """Nx3 object-frame points whose convex hull is the visual mesh (silhouettes)."""
    mesh = object_mesh(obj)
    return np.unique(np.round(mesh.vertices, 9), axis=0)
