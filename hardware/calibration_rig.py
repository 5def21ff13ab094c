"""Calibration sessions on the rig: the hand-eye recording and the marker visit, the operator in the loop.

``record_hand_eye`` moves the arm (a ``URArm``, its checked ``move_tcp``)
through ``hand_eye.hand_eye_poses`` around where the TCP stands, takes a
left frame at each, and writes a recording directory: ``left_NNN.png`` and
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
from clutter_search.interfaces import CalibrationError, StereoCalibration, StereoCamera
from clutter_search.kinematics import pose_from_matrix
from hardware.hand_eye import CharucoSpec, HandEyeResult, HandEyeSample, collect_samples, find_board, solve_hand_eye
from hardware.marker_check import VISIT_SPEED_MPS, MarkerSighting, MarkerVisit, locate_marker, plan_marker_visit

logger = logging.getLogger(__name__)

RECORDING_FILE = "hand_eye.json"


def record_hand_eye(arm, camera: StereoCamera, spec: CharucoSpec, poses: list[np.ndarray], out_dir: Path, *,
                    speed_mps: float, progress: Callable[[str], None] = logger.info) -> Path:
    """Visit poses (UR poses (6,) in base) with arm.move_tcp at speed_mps, a left frame at each, into out_dir.

    The arm ends where it started. Returns the recording file. ArmFault
    from any move goes on up (the arm halted, the poses so far recorded).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    start = np.asarray(arm.tcp_pose(), dtype=float)
    entries: list[dict] = []
    rectified = {"value": False}
    recording = out_dir / RECORDING_FILE

    def capture() -> np.ndarray:
        frame = camera.capture()
        rectified["value"] = frame.rectified
        return frame.left

    def saved(k: int, image: np.ndarray, sample: HandEyeSample) -> None:
        name = f"left_{k:03d}.png"
        with atomic_path(out_dir / name) as tmp:
            if not cv2.imwrite(str(tmp), image):
                raise OSError(f"{out_dir / name}: could not write the image")
        entries.append({"image": name, "tcp_pose_base": pose_from_matrix(sample.tcp2base).tolist(),
                        "commanded_pose_base": np.asarray(poses[k], dtype=float).tolist()})
        atomic_write(recording, json.dumps({"board": asdict(spec), "rectified": rectified["value"],
                                            "poses": entries}, indent=1))
        progress(f"pose {k + 1}/{len(poses)}: {name}")

    collect_samples(poses, lambda pose: arm.move_tcp(pose, speed_mps, "hand-eye pose"), arm.tcp_pose, capture,
                    lambda image: None, on_pose=saved)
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
    arm.move_joints(visit.front_q, "in front of the shelf, before the marker")
    arm.move_tcp(visit.above_pose, VISIT_SPEED_MPS, "above the marker")
    reached = np.asarray(arm.tcp_pose(), dtype=float)
    wait(f"the tool tip should stand {height_m * 1000:.0f} mm above the marker's centre; measure the gap and the "
         "sideways offset, then press Enter to back out")
    arm.move_tcp(visit.front_pose, arm.config.move_speed_mps, "back out in front of the shelf")
    arm.home()
    return VisitReport(sighting, visit, reached)


def cam2base_entry(result: HandEyeResult) -> dict:
    """The printable summary of a solution: camera and board poses as UR poses, residuals."""
    return {"cam2base_pose": pose_from_matrix(result.cam2base).tolist(),
            "board2tcp_pose": pose_from_matrix(result.board2tcp).tolist(),
            "rms_px": result.rms_px, "max_residual_mm": float(result.residual_mm.max()), "poses_used": result.used}
