"""Calibration sessions on the rig: the hand-eye recording and the marker visit, the operator in the loop.

``record_hand_eye`` moves the arm (a ``URArm``, its checked ``move_tcp``)
through ``hand_eye.hand_eye_poses`` around where the TCP stands, takes a
left frame at each (saying whether the board is in it), and writes a
recording directory: ``left_NNN.png`` and
``hand_eye.json`` (the board, the TCP pose the controller read at each
frame, the pose commanded), rewritten atomically after every pose so an
interrupted session keeps what it took. ``solve_recording`` finds the board
in a recording's images and solves camera -> base; the same function serves
a live session and a recording solved again later.

``visit_marker`` localises an ArUco marker on the shelf floor and takes the
tool slowly to a point above it (``hardware.marker_check``), asking before
the first motion and waiting while the operator measures.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from clutter_search.atomic_io import atomic_path, atomic_write
from clutter_search.interfaces import ArmFault, CalibrationError, StereoCalibration, StereoCamera
from hardware.hand_eye import CharucoSpec, HandEyeResult, HandEyeSample, find_board, solve_hand_eye
from hardware.marker_check import VISIT_SPEED_MPS, MarkerSighting, MarkerVisit, locate_marker, plan_marker_visit
from hardware.ur_safety import BEYOND_SAFETY_LIMITS, NO_IK_SOLUTION

logger = logging.getLogger(__name__)

RECORDING_FILE = "hand_eye.json"


#: ArmFault codes of a move refused before anything was sent: the arm stands where it stood, unharmed
REFUSED_BEFORE_MOTION = ("envelope", NO_IK_SOLUTION, BEYOND_SAFETY_LIMITS)


def record_hand_eye(arm, camera: StereoCamera, calib: StereoCalibration, spec: CharucoSpec,
                    poses: list[np.ndarray], out_dir: Path, *, speed_mps: float,
                    progress: Callable[[str], None] = logger.info) -> Path:
    """Visit poses (UR poses (6,) in base, the first the centre) at speed_mps, a left frame at each, into out_dir.

    Each pose is visited from the centre and the arm returns there before
    the next (a star, so no move is longer than one pose's tilt and shift;
    a moveL between two tilted poses may pass near a wrist singularity).
    A pose whose move is refused before anything is sent (the envelope,
    the whole-path check, the controller's IK or safety limits) is skipped
    and said so; the board is looked for in each frame as it is taken, so
    the operator sees at once where it is lost. The arm ends where it
    started. Returns the recording file. Any other ArmFault goes on up (the
    arm halted; the poses so far are recorded).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    start = np.asarray(arm.tcp_pose(), dtype=float)
    entries: list[dict] = []
    recording = out_dir / RECORDING_FILE

    def visit(k: int, pose: np.ndarray) -> None:
        frame = camera.capture()
        tcp_pose = np.asarray(arm.tcp_pose(), dtype=float)
        sighting = find_board(frame.left, spec, calib, rectified=frame.rectified)
        name = f"left_{k:03d}.png"
        with atomic_path(out_dir / name) as tmp:
            if not cv2.imwrite(str(tmp), frame.left):
                raise OSError(f"{out_dir / name}: could not write the image")
        entries.append({"image": name, "tcp_pose_base": tcp_pose.tolist(),
                        "commanded_pose_base": np.asarray(pose, dtype=float).tolist()})
        atomic_write(recording, json.dumps({"board": asdict(spec), "rectified": frame.rectified,
                                            "poses": entries}, indent=1))
        seen = (f"board found, {len(sighting.object_points)} corners, {sighting.rms_px:.2f} px RMS"
                if sighting is not None else "board NOT found (out of view, blurred or too oblique)")
        progress(f"pose {k + 1}/{len(poses)}: {seen}")

    centre = np.asarray(poses[0], dtype=float)
    arm.move_tcp(centre, speed_mps, "hand-eye centre pose")
    for k, pose in enumerate(poses):
        if k > 0:
            try:
                arm.move_tcp(pose, speed_mps, f"hand-eye pose {k + 1}")
            except ArmFault as exc:
                if exc.code not in REFUSED_BEFORE_MOTION:
                    raise
                progress(f"pose {k + 1}/{len(poses)}: skipped, refused before moving ({exc.code}): {exc.reason}")
                continue
        visit(k, pose)
        if k > 0:
            arm.move_tcp(centre, speed_mps, "back to the hand-eye centre pose")
    arm.move_tcp(start, speed_mps, "back to where the hand-eye session started")
    return recording


@dataclass(frozen=True)
class Recording:
    """A hand-eye recording read back: the board, whether frames are rectified, images and TCP poses (6,)."""

    spec: CharucoSpec
    rectified: bool
    images: list[Path]
    tcp_poses: list[np.ndarray]


def load_recording(directory: Path) -> Recording:
    """Read ``directory/hand_eye.json``; CalibrationError naming the file and field on anything malformed."""
    path = directory / RECORDING_FILE
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise CalibrationError(f"{path}: expected a hand-eye recording ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"{path}: not JSON ({exc})") from None
    try:
        board = data["board"]
        spec = CharucoSpec(tuple(board["squares"]), float(board["square_m"]), float(board["marker_m"]),
                           str(board["dictionary"]))
        images, poses = [], []
        for k, entry in enumerate(data["poses"]):
            pose = np.asarray(entry["tcp_pose_base"], dtype=float)
            if pose.shape != (6,) or not np.all(np.isfinite(pose)):
                raise ValueError(f"poses[{k}].tcp_pose_base: expected 6 finite numbers, got {entry['tcp_pose_base']}")
            images.append(directory / str(entry["image"]))
            poses.append(pose)
        rectified = bool(data.get("rectified", False))
    except (KeyError, TypeError) as exc:
        raise CalibrationError(f"{path}: missing or malformed field {exc}") from None
    except ValueError as exc:
        raise CalibrationError(f"{path}: {exc}") from None
    return Recording(spec, rectified, images, poses)


def solve_recording(directory: Path, calib: StereoCalibration, **solve_options) -> tuple[HandEyeResult, int]:
    """(cam2base solution, poses in the recording) from a hand-eye recording directory."""
    from clutter_search.kinematics import matrix_from_pose
    from clutter_search.stereo import StereoRectifier

    rec = load_recording(directory)
    samples = []
    for image_path, pose in zip(rec.images, rec.tcp_poses):
        image = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise CalibrationError(f"{image_path}: not a readable image")
        sighting = find_board(image, rec.spec, calib, rectified=rec.rectified)
        if sighting is None:
            logger.warning("%s: board not found", image_path.name)
        samples.append(HandEyeSample(matrix_from_pose(pose), sighting))
    return solve_hand_eye(samples, StereoRectifier(calib).K_rect, **solve_options), len(samples)


@dataclass(frozen=True)
class VisitReport:
    """What a marker visit did: where the marker was seen, the motions, the TCP where it stopped above it."""

    sighting: MarkerSighting
    visit: MarkerVisit
    reached_pose: np.ndarray


def visit_marker(arm, camera: StereoCamera, calib: StereoCalibration, cam2shelf: np.ndarray, *,
                 marker_id: int = 0, dictionary: str = "DICT_5X5_100", height_m: float = 0.02,
                 confirm: Callable[[str], bool], wait: Callable[[str], None]) -> VisitReport | None:
    """Localise the marker, ask, take the tool to height_m above it at VISIT_SPEED_MPS, wait, back out, go home.

    confirm(question) before the first motion (False: nothing moves, None
    returned); wait(message) while the tool stands above the marker.
    """
    frame = camera.capture()
    sighting = locate_marker(frame.left, frame.right, calib, cam2shelf, marker_id=marker_id, dictionary=dictionary,
                             rectified=frame.rectified)
    visit = plan_marker_visit(sighting.centre_shelf, arm.config, height_m=height_m)
    above = np.round(visit.above_shelf * 1000, 1).tolist()
    if not confirm(f"marker {marker_id} seen at {np.round(sighting.centre_shelf * 1000, 1).tolist()} mm (shelf); "
                   f"move the tool to {above} mm (shelf), {height_m * 1000:.0f} mm above it, the last part at "
                   f"{VISIT_SPEED_MPS * 1000:.0f} mm/s?"):
        return None
    arm.move_joints(visit.entry_q, "above the front waypoint, before the marker")
    arm.move_tcp(visit.front_pose, arm.config.move_speed_mps, "down to the front waypoint")
    arm.move_tcp(visit.above_pose, VISIT_SPEED_MPS, "above the marker")
    reached = np.asarray(arm.tcp_pose(), dtype=float)
    wait(f"the underside of the tool tip should stand {height_m * 1000:.0f} mm above the marker's centre "
         f"(its axis {(visit.above_shelf[2] - sighting.centre_shelf[2]) * 1000:.0f} mm); measure the gap and the "
         "sideways offset, then press Enter to back out")
    arm.move_tcp(visit.front_pose, arm.config.move_speed_mps, "back out in front of the shelf")
    arm.move_tcp(visit.entry_pose, arm.config.move_speed_mps, "up from the front waypoint")
    arm.home()
    return VisitReport(sighting, visit, reached)
