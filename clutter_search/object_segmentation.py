"""One learning view's object from stereo depth: the shelf floor by RANSAC, the walls, the blob nearest the camera.

For ``clutter-search db learn`` (:mod:`clutter_search.object_learning`): the
object stands alone on the shelf floor in front of the camera. The search
runs on every ``work_step``-th pixel of the depth (rectified left camera,
metres), cut to the working range:

1. the floor: the plane with most support whose normal is within
   ``floor_max_tilt_deg`` of the camera's up (seed 004's table removal),
   RANSAC on a subsample, refined by least squares on its inliers; points on
   or below it go;
2. walls and the ceiling: planes at right angles to the floor or parallel to
   it whose largest connected region is wider than any grocery
   (``wall_min_width_m``) or runs off the image seen at a slant;
3. the rest is grouped into 4-connected blobs, cut where the depth jumps;
   the nearest large enough one that stands on the floor and does not
   continue a wall's depth is the object. Its mask is the blob's convex hull
   (stereo leaves holes in plain faces), at the depth's full size; its
   points give its height above the floor.

A view is refused (:class:`ViewRefused`, the reason in words) when no blob
is large enough, when another blob of comparable size wholly in view stands
about as near (two things in view), when what stands there continues a wall
(against a wall, or a face running off the image), or when the object's
mask touches the image border (part of it is cut off).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from clutter_search.interfaces import DepthImage

logger = logging.getLogger(__name__)


#: Least-squares refinements of a RANSAC plane (each on the inliers of the previous one).
_REFINE_STEPS = 4


class ViewRefused(ValueError):
    """A learning view shows no single whole object; the message says why (the operator retakes it)."""


@dataclass(frozen=True)
class SegmentationConfig:
    """Thresholds of the learning views' segmentation."""

    #: Points nearer or farther than this (along the optical axis, metres) are ignored.
    z_min_m: float = 0.2
    z_max_m: float = 1.5
    #: Points fitted by each RANSAC plane search (a random subsample of the valid ones).
    ransac_points: int = 1200
    #: Plane hypotheses tried per search.
    ransac_iterations: int = 1000
    #: Least share of the valid points within plane_tolerance_m of the floor (its far part is noisy: 12-15 % are).
    floor_min_share: float = 0.05
    #: A point this near a plane lies on it, metres.
    plane_tolerance_m: float = 0.006
    #: The floor's normal lies within this angle of the camera's up (its -y axis), degrees.
    floor_max_tilt_deg: float = 40.0
    #: Object points stand at least this far above the floor, metres (stereo noise on the floor is below).
    above_floor_m: float = 0.008
    #: A wall or ceiling plane's inliers span at least this far horizontally (2nd to 98th percentile), metres:
    #: more than any grocery's face is wide, so an object's flat face is never taken for one.
    wall_min_width_m: float = 0.25
    #: A plane region running off the image is a wall when seen this slanted: |cos| of its normal to the
    #: viewing ray below this (side walls and the ceiling are seen at a grazing angle).
    wall_slant_max_cos: float = 0.6
    #: Planes (walls, ceiling, board edges, object faces) searched at most.
    max_planes: int = 7
    #: An object's blob reaches down to this height above the floor (2nd percentile of its points), metres:
    #: it stands on the floor (a board edge or the upper level does not).
    stands_below_m: float = 0.03
    #: Neighbouring pixels whose depths differ by more than this belong to different blobs, metres.
    depth_step_m: float = 0.02
    #: Smallest object blob, pixels.
    min_blob_px: int = 2000
    #: A second blob with at least this share of the object blob's pixels ...
    rival_share: float = 0.25
    #: ... whose median depth is within this of the object blob's makes the view ambiguous, metres.
    rival_depth_m: float = 0.15
    #: Closing of the object blob (fills stereo's holes in plain faces), working pixels (odd).
    close_px: int = 5
    #: The search runs on every work_step-th pixel of each row and column (the stereo is matched at half
    #: resolution anyway; the image refines the mask's edges afterwards).
    work_step: int = 2
    #: Seeds the RANSAC subsampling and hypotheses.
    seed: int = 0


@dataclass(frozen=True)
class ViewSegment:
    """The object in one learning view.

    mask: HxW bool, True on the object (the closed, hole-filled blob), in the
    rectified left image. bbox_px: (x0, y0, x1, y1) exclusive upper bounds of
    the mask. floor_normal_cam: (3,) unit normal of the floor, camera frame,
    pointing up; floor_offset_m: d of ``n . p + d = 0`` for floor points p.
    points_cam: Nx3 float64 stereo points of the object (before closing),
    metres, camera frame. height_m: the object's top above the floor (98th
    percentile of its points' heights), metres.
    """

    mask: np.ndarray
    bbox_px: tuple[int, int, int, int]
    floor_normal_cam: np.ndarray
    floor_offset_m: float
    points_cam: np.ndarray
    height_m: float

    def heights_m(self, points_cam: np.ndarray) -> np.ndarray:
        """Heights above the floor of Nx3 camera-frame points, metres."""
        return points_cam @ self.floor_normal_cam + self.floor_offset_m


def points_from_depth(depth: DepthImage) -> np.ndarray:
    """HxWx3 float64 camera-frame points (metres) of a depth image; NaN where it is invalid."""
    h, w = depth.z_m.shape
    K = depth.K
    us, vs = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    z = np.where(depth.valid, depth.z_m, np.nan).astype(np.float64)
    return np.dstack([(us - K[0, 2]) * z / K[0, 0], (vs - K[1, 2]) * z / K[1, 1], z])


def fit_plane_ransac(points: np.ndarray, rng: np.random.Generator, iterations: int, tolerance_m: float,
                     normal_ok=None) -> tuple[np.ndarray, float] | None:
    """The plane through most of Nx3 ``points`` (metres): (unit normal, d) with ``normal . p + d = 0``, or None.

    Hypotheses from three random points, scored all at once; ``normal_ok(N x 3 normals) -> N bool`` limits
    their orientation. The best one is refined by a least-squares fit (SVD) to its inliers, kept if the
    refined normal still passes.
    """
    if len(points) < 3:
        return None
    a, b, c = (points[rng.integers(0, len(points), size=iterations)] for _ in range(3))
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1)
    good = lengths > 1e-9
    normals = normals[good] / lengths[good, None]
    if normal_ok is not None:
        keep = normal_ok(normals)
        normals, a = normals[keep], a[good][keep]
    else:
        a = a[good]
    if not len(normals):
        return None
    ds = -np.einsum("ij,ij->i", normals, a)
    counts = np.zeros(len(normals), np.int64)
    for start in range(0, len(normals), 64):  # 64 hypotheses x N points at a time
        dist = np.abs(points @ normals[start:start + 64].T + ds[start:start + 64])
        counts[start:start + 64] = np.count_nonzero(dist < tolerance_m, axis=0)
    best = int(np.argmax(counts))
    normal, d = normals[best], float(ds[best])
    for _ in range(_REFINE_STEPS):  # three points' plane tilts with their noise; the inliers' fit does not
        inliers = np.abs(points @ normal + d) < tolerance_m
        if np.count_nonzero(inliers) < 3:
            break
        centre = points[inliers].mean(axis=0)
        refined = np.linalg.svd(points[inliers] - centre, full_matrices=False)[2][2]
        refined = refined if refined @ normal > 0 else -refined
        if normal_ok is not None and not normal_ok(refined[None])[0]:
            break
        normal, d = refined, -float(refined @ centre)
    return normal, d


class ViewSegmenter:
    """Segments learning views (one config; its RNG seeded per view so a view's result depends on it alone)."""

    def __init__(self, config: SegmentationConfig = SegmentationConfig()) -> None:
        self.config = config

    def segment(self, depth: DepthImage) -> ViewSegment:
        """The object of one view's depth (rectified left camera); ViewRefused saying why there is none.

        The search runs on every ``work_step``-th pixel (pixel thresholds are of the full image); the mask
        is returned at the depth's full size.
        """
        c = self.config
        step = c.work_step
        rng = np.random.default_rng(c.seed)
        K = depth.K.copy()
        K[:2] /= step  # pixel (step u, step v) of the full image is pixel (u, v) here
        xyz = points_from_depth(DepthImage(depth.z_m[::step, ::step], depth.valid[::step, ::step], K))
        self._min_px = max(1, c.min_blob_px // step**2)
        z = xyz[:, :, 2]
        usable = np.isfinite(z) & (z >= c.z_min_m) & (z <= c.z_max_m)
        if np.count_nonzero(usable) < self._min_px:
            raise ViewRefused(f"the stereo depth is almost empty ({np.count_nonzero(usable) * step**2} points "
                              f"between {c.z_min_m} and {c.z_max_m} m): is the lens covered or the scene dark?")
        normal, offset = self._floor(xyz[usable], rng)
        height = np.where(usable, xyz @ normal + offset, np.nan)
        rest = usable & (height > c.above_floor_m)
        walls = self._walls(xyz, rest, normal, rng)
        blob = self._object_blob(rest & ~walls, z, height, walls)
        h, w = depth.z_m.shape
        mask = cv2.resize(self._filled(blob).astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
        ys, xs = np.nonzero(mask)
        bbox = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
        if bbox[0] == 0 or bbox[1] == 0 or bbox[2] >= w - step or bbox[3] >= h - step:
            raise ViewRefused(f"the object touches the image border (its box {bbox} in the {w}x{h} image): "
                              "part of it is cut off; move it (or the camera) so that all of it is in view")
        points = xyz[blob]
        heights = points @ normal + offset
        return ViewSegment(mask, bbox, normal, offset, points, float(np.percentile(heights, 98)))

    def _floor(self, points: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, float]:
        c = self.config
        sample = points[rng.choice(len(points), size=min(c.ransac_points, len(points)), replace=False)]
        cos_tilt = np.cos(np.radians(c.floor_max_tilt_deg))
        # camera y points down in the image: the floor's up normal is near -y
        found = fit_plane_ransac(sample, rng, c.ransac_iterations, c.plane_tolerance_m,
                                 lambda n: np.abs(n[:, 1]) >= cos_tilt)
        if found is None or np.count_nonzero(np.abs(sample @ found[0] + found[1]) < c.plane_tolerance_m) \
                < c.floor_min_share * len(sample):
            raise ViewRefused("no shelf floor found in the depth (no large plane facing up): the object must "
                              "stand on the shelf floor, with the floor in view in front of it")
        normal, d = found
        if d < 0:  # orient the normal toward the camera (the origin is above the floor)
            normal, d = -normal, -d
        return normal, d

    def _walls(self, xyz: np.ndarray, rest: np.ndarray, up: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """HxW bool: points of ``rest`` on walls or the ceiling.

        A wall is the largest 8-connected region of a plane's inliers (at right angles to the floor, or
        parallel to it; never joined across a depth jump) that is wider than any grocery, or that runs off
        the image seen at a slant (a side wall; an object's face that fills the view faces the camera and
        stays, to be refused); only that region goes, so an object's face coplanar with a line on another
        surface is not taken with it.
        """
        c = self.config
        walls = np.zeros(rest.shape, bool)
        left = rest.copy()
        cuts = _depth_edges(xyz[:, :, 2], c.depth_step_m).astype(np.uint8)
        for _ in range(c.max_planes):
            pts = xyz[left]
            if len(pts) < self._min_px:
                break
            take = rng.choice(len(pts), size=min(c.ransac_points, len(pts)), replace=False)
            found = fit_plane_ransac(pts[take], rng, c.ransac_iterations, c.plane_tolerance_m,
                                     lambda n: (np.abs(n @ up) < 0.15) | (np.abs(n @ up) > 0.95))
            if found is None:
                break
            normal, d = found
            on = left & (np.abs(np.nan_to_num(xyz @ normal + d, nan=1.0)) < c.plane_tolerance_m)
            region = _largest_region(on, cuts)
            if np.count_nonzero(region) < self._min_px:
                break
            pts_region = xyz[region]
            ray = pts_region.mean(axis=0) / np.linalg.norm(pts_region.mean(axis=0))
            slanted = abs(float(normal @ ray)) < c.wall_slant_max_cos
            if (_touches_border(region) and slanted) or \
                    _horizontal_extent_m(pts_region, normal, up) >= c.wall_min_width_m:
                walls |= region
            left &= ~region  # an object's face: kept, and not searched again
        return walls

    def _object_blob(self, rest: np.ndarray, z: np.ndarray, height: np.ndarray, walls: np.ndarray) -> np.ndarray:
        """HxW bool: of the blobs of ``rest`` that stand on the floor, the one nearest the camera.

        A blob whose edge continues the depth of the walls around it is what the wall planes left of a
        corner, not a thing in front of them.

        ViewRefused when there is none, or when another one that is wholly in view (not a wall's remains),
        large and about as near stands there too.
        """
        c = self.config
        # 4-connected: a diagonal chain of stereo speckle does not join two things (an opening would also
        # erase a plain side face's sparse points)
        parts = (rest & ~_depth_edges(z, c.depth_step_m)).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(parts, connectivity=4)
        blobs, wall_like = [], 0
        for i in range(1, n):
            if stats[i, cv2.CC_STAT_AREA] < self._min_px:
                continue
            blob = labels == i
            if np.percentile(height[blob], 2) >= c.stands_below_m:
                continue
            if _continues_walls(blob, walls, z, c.depth_step_m, self._min_px // 20):
                wall_like += 1
                continue
            blobs.append((float(np.median(z[blob])), int(stats[i, cv2.CC_STAT_AREA]), i, _touches_border(blob)))
        if not blobs and wall_like:
            raise ViewRefused("no whole object in view: what stands there continues a wall or a plane that runs "
                              "off the image (an object against a wall, or touching the image border): stand it "
                              "in the middle of the view, clear of the walls")
        if not blobs:
            raise ViewRefused(f"no object in view: nothing stands on the floor with at least {c.min_blob_px} "
                              "pixels of stereo depth in front of the walls")
        z_near, area, label, _ = min(blobs)
        rivals = [b for b in blobs if b[2] != label and not b[3] and b[1] >= c.rival_share * area
                  and b[0] - z_near < c.rival_depth_m]
        if rivals:
            raise ViewRefused(f"{1 + len(rivals)} things in view (blobs of {area} and "
                              f"{', '.join(str(b[1]) for b in rivals)} pixels at {z_near:.2f} m and "
                              f"{', '.join(f'{b[0]:.2f}' for b in rivals)} m): only the object may stand there")
        return labels == label

    def _filled(self, blob: np.ndarray) -> np.ndarray:
        """The blob closed and filled to its convex hull (stereo leaves holes where a face is plain)."""
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.config.close_px, self.config.close_px))
        closed = cv2.morphologyEx(blob.astype(np.uint8), cv2.MORPH_CLOSE, k)
        contours, _ = cv2.findContours(closed, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        filled = np.zeros_like(closed)
        # groceries are convex seen from any side: the hull restores a plain face's missing corner
        cv2.fillConvexPoly(filled, cv2.convexHull(np.concatenate(contours)), 1)
        return filled.astype(bool)


def _horizontal_extent_m(points: np.ndarray, normal: np.ndarray, up: np.ndarray) -> float:
    """Largest horizontal spread (2nd to 98th percentile) of Nx3 points on a plane of ``normal``, metres."""
    centred = points - points.mean(axis=0)
    flat = centred - np.outer(centred @ up, up)
    if abs(normal @ up) < 0.5:  # a wall: along it only (its normal is horizontal too)
        flat -= np.outer(flat @ normal, normal)
    axis = np.linalg.svd(flat[:: max(1, len(flat) // 2000)], full_matrices=False)[2][0]
    along = flat @ axis
    return float(np.percentile(along, 98) - np.percentile(along, 2))


def _largest_region(mask: np.ndarray, cuts: np.ndarray) -> np.ndarray:
    """HxW bool: the largest 8-connected region of ``mask`` after closing its stereo speckle gaps, never across
    ``cuts`` (HxW uint8, 1 where the depth jumps, so that a lid does not join the wall behind it)."""
    closed = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) * (1 - cuts)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    if n < 2:
        return np.zeros(mask.shape, bool)
    return (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))) & mask


def _touches_border(mask: np.ndarray) -> bool:
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


def _depth_edges(z: np.ndarray, step_m: float) -> np.ndarray:
    """HxW bool: pixels whose depth differs from a 4-neighbour's by more than ``step_m`` (NaN: no edge)."""
    edges = np.zeros(z.shape, bool)
    with np.errstate(invalid="ignore"):
        dx = np.abs(np.diff(z, axis=1)) > step_m
        dy = np.abs(np.diff(z, axis=0)) > step_m
    edges[:, :-1] |= dx
    edges[:, 1:] |= dx
    edges[:-1] |= dy
    edges[1:] |= dy
    return edges


def _continues_walls(blob: np.ndarray, walls: np.ndarray, z: np.ndarray, step_m: float, min_ring_px: int) -> bool:
    """Whether the wall pixels just around ``blob`` (HxW bool; at least ``min_ring_px`` of them) lie at the depth
    of its own edge (within twice ``step_m``)."""
    k = np.ones((5, 5), np.uint8)
    ring = (cv2.dilate(blob.astype(np.uint8), k) > 0) & walls
    if np.count_nonzero(ring) < max(1, min_ring_px):
        return False
    edge = blob & ~(cv2.erode(blob.astype(np.uint8), k) > 0)
    return abs(float(np.median(z[ring])) - float(np.median(z[edge]))) < 2 * step_m
