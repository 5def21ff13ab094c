"""Hand-eye calibration: camera -> base from a ChArUco board on the tool, seen at several arm poses.

The camera stands still beside the arm (eye-to-hand); the board is fixed to
the tool. At each pose the controller gives ``tcp2base`` and the camera the
board's pose ``board2cam`` (cv2.aruco ChArUco corners, cv2.solvePnP on the
rectified left camera, the perception's ``cam`` frame). The unknowns
``cam2base`` and ``board2tcp`` are constant, so for every pose

    board2cam_i = inv(cam2base) @ tcp2base_i @ board2tcp,

the robot-world/hand-eye problem that ``cv2.calibrateRobotWorldHandEye``
solves (its "camera" is the board here and its "world" our camera).
The result is checked by its residuals: every pose's board reprojected
through the solved chain against the corners found (pixels) and the board's
position predicted against the one measured (millimetres).

Frames and units: 4x4 float64 homogeneous transforms ``a2b`` mapping points
of frame a into frame b (the pose of a in b); metres, radians unless named.
The board frame is OpenCV's ChArUco frame: origin at the outer corner of
the printed squares next to marker 0, x along the columns, y along the
rows, z into the print.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from clutter_search.interfaces import CalibrationError, StereoCalibration
from clutter_search.kinematics import matrix_from_pose, pose_from_matrix

logger = logging.getLogger(__name__)

#: fewest poses with the board found that a hand-eye solution is computed from
MIN_POSES = 6
#: fewest ChArUco corners a pose is used with (fewer give a poorly conditioned board pose)
MIN_CORNERS = 8
#: the tool must turn at least this much between poses (degrees): rotations about one axis only leave the
#: translation along it undetermined
MIN_ROTATION_SPREAD_DEG = 10.0
#: largest RMS reprojection of the board through the solved chain accepted, pixels
MAX_RESIDUAL_PX = 2.0


@dataclass(frozen=True)
class CharucoSpec:
    """A printed ChArUco board: squares (columns, rows), their side and the markers' side in metres.

    dictionary: the cv2.aruco predefined dictionary's name. Print it with
    ``clutter-search calibrate handeye --print-board OUT.png`` and measure
    the printed square: ``square_m`` must be the print's, not the file's.
    """

    squares: tuple[int, int] = (5, 7)
    square_m: float = 0.03
    marker_m: float = 0.022
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        if min(self.squares) < 3:
            raise ValueError(f"ChArUco board {self.squares}: need at least 3x3 squares")
        if not 0 < self.marker_m < self.square_m:
            raise ValueError(f"ChArUco marker side {self.marker_m} m: expected between 0 and the square's "
                             f"{self.square_m} m")
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"ArUco dictionary {self.dictionary!r}: expected a cv2.aruco name such as DICT_5X5_100")

    def board(self) -> cv2.aruco.CharucoBoard:
        """The cv2.aruco board object."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(self.squares, self.square_m, self.marker_m, dictionary)

    def image(self, px_per_square: int = 100, margin_px: int = 40) -> np.ndarray:
        """HxW uint8 print of the board with a white margin; board point (x, y) m is at pixel
        (margin + x / square_m * px_per_square - 0.5, same for y) (pixel centres at integers)."""
        cols, rows = self.squares
        size = (cols * px_per_square + 2 * margin_px, rows * px_per_square + 2 * margin_px)
        return self.board().generateImage(size, marginSize=margin_px)


@dataclass(frozen=True)
class BoardSighting:
    """The board found in one image: board2cam (4x4, rectified left camera), its corners, RMS reprojection."""

    board2cam: np.ndarray
    object_points: np.ndarray  # Nx3 float32, board frame, metres
    image_points: np.ndarray  # Nx2 float32, rectified left image, pixels
    rms_px: float


def _rectified_points(points: np.ndarray, calib: StereoCalibration | None, rectified: bool, rect) -> np.ndarray:
    if rectified or calib is None:
        return points.reshape(-1, 2)
    return cv2.undistortPoints(points.reshape(-1, 1, 2), calib.K1, calib.D1, R=rect.R1, P=rect.P1).reshape(-1, 2)


def find_board(image: np.ndarray, spec: CharucoSpec, calib: StereoCalibration, *, rectified: bool = False
               ) -> BoardSighting | None:
    """The ChArUco board's pose in the rectified left camera, or None when fewer than MIN_CORNERS are found.

    image: HxW(x3) uint8 left image, as taken (a Bumblebee2 frame) unless
    ``rectified``. The corners are found in the image as taken and moved into
    the rectified image (as ``calibrate.cam2shelf_from_board`` does), where
    the pose is solved with the rectified intrinsics.
    """
    from clutter_search.stereo import StereoRectifier

    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    board = spec.board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    if ids is None or len(ids) < MIN_CORNERS:
        return None
    obj, img = board.matchImagePoints(corners, ids)
    rect = StereoRectifier(calib)
    img = np.ascontiguousarray(_rectified_points(img, calib, rectified, rect), dtype=np.float32)
    obj = np.ascontiguousarray(obj.reshape(-1, 3), dtype=np.float32)
    ok, rvec, tvec = cv2.solvePnP(obj, img, rect.K_rect, None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, rect.K_rect, None, rvec, tvec)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, rect.K_rect, None)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - img) ** 2, axis=1))))
    board2cam = np.eye(4)
    board2cam[:3, :3], board2cam[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    return BoardSighting(board2cam, obj, img, rms)


@dataclass(frozen=True)
class HandEyeSample:
    """One pose: tcp2base (4x4, from the controller) and the board seen there (None: not found)."""

    tcp2base: np.ndarray
    sighting: BoardSighting | None


@dataclass(frozen=True)
class HandEyeResult:
    """cam2base, board2tcp (4x4) and how well every used pose agrees with them.

    residual_px: per used pose, RMS distance (pixels, rectified left image)
    between the corners found and the board reprojected through
    ``inv(cam2base) @ tcp2base @ board2tcp``; residual_mm: per used pose,
    distance between the board origin so predicted and as measured.
    """

    cam2base: np.ndarray
    board2tcp: np.ndarray
    residual_px: np.ndarray
    residual_mm: np.ndarray
    used: int

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(np.mean(self.residual_px ** 2)))


def _inverse(t: np.ndarray) -> np.ndarray:
    inv = np.eye(4)
    inv[:3, :3] = t[:3, :3].T
    inv[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return inv


def _rotation_spread_deg(transforms: list[np.ndarray]) -> float:
    """Largest rotation angle (degrees) between the first transform and any other."""
    first = transforms[0][:3, :3]
    angles = [np.degrees(np.arccos(np.clip((np.trace(first.T @ t[:3, :3]) - 1) / 2, -1, 1))) for t in transforms]
    return float(max(angles))


def _transform(params: np.ndarray) -> np.ndarray:
    """4x4 from (6,) [rotation vector, translation]."""
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = cv2.Rodrigues(params[:3])[0], params[3:]
    return t


def _params(t: np.ndarray) -> np.ndarray:
    return np.concatenate([cv2.Rodrigues(t[:3, :3])[0].ravel(), t[:3, 3]])


def _refine(cam2base: np.ndarray, board2tcp: np.ndarray, used: list[HandEyeSample], K_rect: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """Both transforms refined together by the corners' reprojection error over all poses (Levenberg-Marquardt).

    The closed form solves rotations first and translations from them, and
    weighs every pose's board pose alike, however far and oblique it was;
    the refinement weighs each corner by what the image says about it.
    """
    from scipy.optimize import least_squares

    def residuals(x: np.ndarray) -> np.ndarray:
        base2cam, b2t = _inverse(_transform(x[:6])), _transform(x[6:])
        out = []
        for s in used:
            predicted = base2cam @ s.tcp2base @ b2t
            projected, _ = cv2.projectPoints(s.sighting.object_points, cv2.Rodrigues(predicted[:3, :3])[0],
                                             predicted[:3, 3], K_rect, None)
            out.append((projected.reshape(-1, 2) - s.sighting.image_points).ravel())
        return np.concatenate(out)

    fit = least_squares(residuals, np.concatenate([_params(cam2base), _params(board2tcp)]), method="lm")
    return _transform(fit.x[:6]), _transform(fit.x[6:])


def solve_hand_eye(samples: list[HandEyeSample], K_rect: np.ndarray, *,
                   max_residual_px: float = MAX_RESIDUAL_PX) -> HandEyeResult:
    """cam2base and board2tcp from poses with the board found.

    cv2.calibrateRobotWorldHandEye (Shah's closed form) gives the start,
    refined by the reprojection error of every corner (``_refine``).

    K_rect: 3x3 rectified left intrinsics (the sightings' camera).
    CalibrationError with fewer than MIN_POSES usable poses, a tool that
    barely turned between them, or an RMS residual above max_residual_px
    (the board moved on the tool, a wrong square size, or the TCP readings
    and the frames do not belong together).
    """
    used = [s for s in samples if s.sighting is not None]
    if len(used) < MIN_POSES:
        raise CalibrationError(f"the board was found at {len(used)} of {len(samples)} poses; need {MIN_POSES}")
    spread = _rotation_spread_deg([s.tcp2base for s in used])
    if spread < MIN_ROTATION_SPREAD_DEG:
        raise CalibrationError(f"the tool turned at most {spread:.1f} deg between poses; need "
                               f"{MIN_ROTATION_SPREAD_DEG} deg about two axes (larger --tilt-deg)")
    # OpenCV's names: its "world" is our camera, its "camera" our board, its "gripper" our TCP.
    cam2board = [_inverse(s.sighting.board2cam) for s in used]
    base2tcp = [_inverse(s.tcp2base) for s in used]
    r_b2w, t_b2w, r_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
        [t[:3, :3] for t in cam2board], [t[:3, 3:] for t in cam2board],
        [t[:3, :3] for t in base2tcp], [t[:3, 3:] for t in base2tcp],
        method=cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH)
    base2cam, tcp2board = np.eye(4), np.eye(4)
    base2cam[:3, :3], base2cam[:3, 3] = r_b2w, np.ravel(t_b2w)
    tcp2board[:3, :3], tcp2board[:3, 3] = r_g2c, np.ravel(t_g2c)
    cam2base, board2tcp = _refine(_inverse(base2cam), _inverse(tcp2board), used, K_rect)
    base2cam = _inverse(cam2base)
    residual_px, residual_mm = [], []
    for s in used:
        predicted = base2cam @ s.tcp2base @ board2tcp
        rvec = cv2.Rodrigues(predicted[:3, :3])[0]
        projected, _ = cv2.projectPoints(s.sighting.object_points, rvec, predicted[:3, 3], K_rect, None)
        err = projected.reshape(-1, 2) - s.sighting.image_points
        residual_px.append(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))
        residual_mm.append(np.linalg.norm(predicted[:3, 3] - s.sighting.board2cam[:3, 3]) * 1000)
    result = HandEyeResult(cam2base, board2tcp, np.array(residual_px), np.array(residual_mm), len(used))
    logger.info("hand-eye from %d poses: RMS %.2f px, board origin within %.1f mm; camera at %s m (base)",
                len(used), result.rms_px, result.residual_mm.max(), np.round(cam2base[:3, 3], 4).tolist())
    if result.rms_px > max_residual_px:
        raise CalibrationError(f"the board reprojects through the solved chain with {result.rms_px:.2f} px RMS, "
                               f"more than {max_residual_px} px: the board moved on the tool, --square-mm is "
                               "wrong, or frames were taken while the arm moved")
    return result


def hand_eye_poses(centre_pose: np.ndarray, count: int = 12, *, tilt_deg: float = 15.0,
                   shift_m: float = 0.04) -> list[np.ndarray]:
    """count UR poses (6,) in base around centre_pose: the first is the centre, the others tilted and shifted.

    Each pose turns the tool by tilt_deg about an axis in its own x-y plane
    (the axis walking round the circle by the golden angle, so consecutive
    poses turn different ways), and by half of tilt_deg about its z axis,
    alternately signed; its position moves up to shift_m along directions
    spread over a sphere. The TCP stays within shift_m of the centre, so a
    board near the TCP stays in view when it is at the centre.
    """
    if count < MIN_POSES:
        raise ValueError(f"hand-eye poses: {count} requested; need at least {MIN_POSES}")
    centre = matrix_from_pose(np.asarray(centre_pose, dtype=float))
    golden = math.pi * (3.0 - math.sqrt(5.0))
    poses = [np.asarray(centre_pose, dtype=float)]
    for k in range(1, count):
        phi = golden * k
        axis = np.array([math.cos(phi), math.sin(phi), 0.0]) * math.radians(tilt_deg)
        axis[2] = math.radians(tilt_deg / 2) * (1 if k % 2 else -1)
        z = 1.0 - 2.0 * (k - 0.5) / (count - 1)
        direction = np.array([math.sqrt(max(0.0, 1 - z * z)) * math.cos(phi * 2),
                              math.sqrt(max(0.0, 1 - z * z)) * math.sin(phi * 2), z])
        t = centre.copy()
        t[:3, :3] = centre[:3, :3] @ cv2.Rodrigues(axis)[0]
        t[:3, 3] = centre[:3, 3] + direction * shift_m
        poses.append(pose_from_matrix(t))
    return poses
