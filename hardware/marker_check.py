"""The whole chain checked by the arm: a marker on the shelf floor localised by the camera, visited by the tool.

An ArUco marker lies on the compartment floor. The camera finds it in
both images (cv2.aruco) and triangulates its corners in the rectified left
camera; ``cam2shelf`` takes its centre into the shelf frame; the arm then
goes, slowly, to ``height_m`` above it with the tool held as for a remove,
through the same front waypoint. The operator measures the gap between the
tool tip and the marker: what differs from ``height_m`` (and the sideways
offset) is the error of the whole chain camera -> shelf -> base -> TCP at
that point, the error a remove meets. The gap is measured below the tool
(the tool's axis stands its radius higher).

Frames: ``cam`` (rectified left camera), ``shelf``, ``base``; metres.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from clutter_search.interfaces import CalibrationError, StereoCalibration
from hardware.ur_config import URArmConfig
from hardware.ur_paths import PathLimits
from hardware.ur_plan import joint_move_to, pose_in_base

logger = logging.getLogger(__name__)

#: how slowly the tool goes from the front waypoint to the point above the marker, m/s
VISIT_SPEED_MPS = 0.02


@dataclass(frozen=True)
class MarkerSighting:
    """centre_shelf / centre_cam: (3,) marker centre, metres, in the shelf / rectified left camera frame.

    normal_shelf: (3,) unit normal out of the marker's printed face (up for
    a marker lying on the floor); width_m, height_m: its sides as measured
    (against the printed side they show how well the stereo measures there).
    """

    centre_shelf: np.ndarray
    centre_cam: np.ndarray
    normal_shelf: np.ndarray
    width_m: float
    height_m: float


def _marker_corners(image: np.ndarray, detector, marker_id: int, dictionary: str, which: str) -> np.ndarray:
    """4x2 float64 image corners of marker_id (cv2.aruco's order); CalibrationError unless found exactly once."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    corners, ids, _ = detector.detectMarkers(grey)
    found = [] if ids is None else [c for c, i in zip(corners, ids.ravel()) if i == marker_id]
    if len(found) != 1:
        seen = [] if ids is None else sorted(int(i) for i in ids.ravel())
        raise CalibrationError(f"ArUco marker {marker_id} ({dictionary}) found {len(found)} times in the {which} "
                               f"image; markers seen: {seen or 'none'}")
    return found[0].reshape(4, 2).astype(np.float64)


def locate_marker(left: np.ndarray, right: np.ndarray, calib: StereoCalibration, cam2shelf: np.ndarray, *,
                  marker_id: int = 0, dictionary: str = "DICT_5X5_100", rectified: bool = False) -> MarkerSighting:
    """The ArUco marker marker_id, found in both images of a stereo frame and triangulated, in the shelf frame.

    left, right: HxW(x3) uint8 images, as taken unless ``rectified``. The
    four corners are triangulated (cv2.triangulatePoints with the rectified
    projections), not solved from one image with the printed size: a marker
    on the floor is seen at a grazing angle, where a fraction of a pixel on
    its short image side moves a one-image pose by millimetres in depth,
    while the disparity of its corners stays well measured. CalibrationError
    when the marker is not found exactly once in each image.
    """
    from clutter_search.stereo import StereoRectifier

    if not hasattr(cv2.aruco, dictionary):
        raise ValueError(f"ArUco dictionary {dictionary!r}: expected a cv2.aruco name such as DICT_5X5_100")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)
    rect = StereoRectifier(calib)
    points = []
    for image, which, K, D, R, P in (("left", "left", calib.K1, calib.D1, rect.R1, rect.P1),
                                     ("right", "right", calib.K2, calib.D2, rect.R2, rect.P2)):
        corners = _marker_corners(left if image == "left" else right, detector, marker_id, dictionary, which)
        if not rectified:
            corners = cv2.undistortPoints(corners.reshape(-1, 1, 2), K, D, R=R, P=P).reshape(-1, 2)
        points.append(corners)
    homogeneous = cv2.triangulatePoints(rect.P1, rect.P2, points[0].T, points[1].T)
    corners_cam = (homogeneous[:3] / homogeneous[3]).T  # 4x3, rectified left camera, metres
    cam2shelf = np.asarray(cam2shelf, dtype=float)
    corners_shelf = corners_cam @ cam2shelf[:3, :3].T + cam2shelf[:3, 3]
    # cv2.aruco's order: top-left, top-right, bottom-right, bottom-left of the printed face
    x_axis = corners_shelf[1] - corners_shelf[0] + corners_shelf[2] - corners_shelf[3]
    y_axis = corners_shelf[0] - corners_shelf[3] + corners_shelf[1] - corners_shelf[2]
    normal = np.cross(x_axis, y_axis)
    sighting = MarkerSighting(corners_shelf.mean(axis=0), corners_cam.mean(axis=0), normal / np.linalg.norm(normal),
                              float(np.linalg.norm(x_axis) / 2), float(np.linalg.norm(y_axis) / 2))
    logger.info("marker %d at %s m (shelf), sides %.1f x %.1f mm", marker_id,
                np.round(sighting.centre_shelf, 4).tolist(), sighting.width_m * 1e3, sighting.height_m * 1e3)
    return sighting


#: how far above the front waypoint the arm arrives from home, m: a joint move straight to the front
#: waypoint of a point near the floor may swing the TCP below the workspace box on its way
ENTRY_RISE_M = 0.08


@dataclass(frozen=True)
class MarkerVisit:
    """The motions of a visit, in order: a moveJ to entry_q (6,) rad (entry_pose, ENTRY_RISE_M above the front
    waypoint), moveL down to front_pose, slowly in to above_pose; back the same way. Poses (6,) UR, base."""

    entry_q: np.ndarray
    entry_pose: np.ndarray
    front_pose: np.ndarray
    above_pose: np.ndarray
    above_shelf: np.ndarray


def plan_marker_visit(point_shelf: np.ndarray, config: URArmConfig, *, height_m: float = 0.02) -> MarkerVisit:
    """The tool, held as for a straight remove, height_m above point_shelf (3,) m, through the front waypoint.

    height_m is the gap below the tool: the TCP (the tool tip's axis) stands
    ``PathLimits.tool_radius_m`` higher, the tool's radius as the path
    checks model it, so a gap of 2 cm keeps the tool as clear of the floor
    as the checks demand. The front waypoint is a remove's
    (``approach_clearance_m`` in front of the opening, on the line into the
    shelf through the point above the marker). ArmFault ``envelope`` when
    the entry is out of reach.
    """
    above = np.asarray(point_shelf, dtype=float) + [0.0, 0.0, height_m + PathLimits().tool_radius_m]
    front = above.copy()
    front[1] = -config.approach_clearance_m
    rotation = np.asarray(config.tool2shelf)
    entry_pose = pose_in_base(front + [0.0, 0.0, ENTRY_RISE_M], rotation, config)
    entry = joint_move_to(entry_pose, config, "above the front waypoint, before the marker")
    return MarkerVisit(np.asarray(entry.target), entry_pose, pose_in_base(front, rotation, config),
                       pose_in_base(above, rotation, config), above)
