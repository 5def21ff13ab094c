"""Stereo calibration files: OpenCV FileStorage YAML with K1, D1, K2, D2, R, T, image_size.

Used by the simulated and the real Bumblebee2 and by replays. The reader
validates every field once and raises :class:`CalibrationError` naming the
file and the field.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from clutter_search.atomic_io import atomic_path
from clutter_search.interfaces import CalibrationError, StereoCalibration

_MATRICES = {"K1": (3, 3), "K2": (3, 3), "R": (3, 3)}
_VECTORS = {"D1": None, "D2": None, "T": 3}


def calibration_to_yaml(calib: StereoCalibration, path: str | os.PathLike, *,
                        cam2shelf: np.ndarray | None = None) -> Path:
    """Write ``calib`` as cv2.FileStorage YAML (atomically); returns the path.

    cam2shelf: 4x4 rectified left camera -> shelf, stored as node
    ``cam2shelf`` beside the calibration (``detect`` reads it there).
    """
    path = Path(path)
    if cam2shelf is not None:
        cam2shelf = check_rigid(cam2shelf, f"{path}: cam2shelf")
    # FileStorage picks the format from the extension: YAML for a target without one
    with atomic_path(path, suffix=path.suffix or ".yml") as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        try:
            for name in ("K1", "D1", "K2", "D2", "R"):
                value = np.asarray(getattr(calib, name), np.float64)
                fs.write(name, value.reshape(1, -1) if value.ndim == 1 else value)
            fs.write("T", np.asarray(calib.T, np.float64).reshape(3, 1))
            fs.write("image_size", np.asarray(calib.image_size, np.int32).reshape(1, 2))
            if cam2shelf is not None:
                fs.write("cam2shelf", cam2shelf)
        finally:
            fs.release()
    return path


def _read_array(node: cv2.FileNode, path: Path, name: str) -> np.ndarray:
    """A FileStorage node as float64 array: an opencv-matrix or a flat number sequence."""
    mat = None
    if node.isMap():
        try:
            mat = node.mat()
        except cv2.error as exc:
            raise CalibrationError(f"{path}: field {name!r} is a malformed opencv-matrix ({exc.err})") from None
    elif node.isSeq():
        items = [node.at(i) for i in range(node.size())]
        if all(item.isReal() or item.isInt() for item in items):
            mat = np.array([item.real() for item in items])
    if mat is None:
        raise CalibrationError(f"{path}: field {name!r} must be an opencv-matrix or a number sequence")
    return np.asarray(mat, np.float64)


def calibration_from_yaml(path: str | os.PathLike) -> StereoCalibration:
    """Read and validate a calibration written by :func:`calibration_to_yaml`
    (or by OpenCV's stereoCalibrate tooling with the same node names)."""
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{path}: no such calibration file")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # OpenCV's parser raises SystemError on some syntax errors
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file ({exc})") from None
    if not fs.isOpened():
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file")
    try:
        values = {}
        for name in (*_MATRICES, *_VECTORS, "image_size"):
            node = fs.getNode(name)
            if node.empty() or node.isNone():
                raise CalibrationError(f"{path}: field {name!r} is missing")
            values[name] = _read_array(node, path, name)
    finally:
        fs.release()
    for name, shape in _MATRICES.items():
        if values[name].shape != shape:
            raise CalibrationError(f"{path}: field {name!r} must be a 3x3 matrix, got shape {values[name].shape}")
    for name in ("D1", "D2"):
        d = values[name].reshape(-1)
        if d.size not in (4, 5, 8, 12, 14):
            raise CalibrationError(f"{path}: field {name!r} must have 4, 5, 8, 12 or 14 coefficients, got {d.size}")
        values[name] = d
    t = values["T"].reshape(-1)
    if t.size != 3:
        raise CalibrationError(f"{path}: field 'T' must have 3 elements, got {t.size}")
    size = values["image_size"].reshape(-1)
    if size.size != 2 or np.any(size <= 0) or np.any(size != np.round(size)):
        raise CalibrationError(f"{path}: field 'image_size' must be two positive integers (width, height), got {size}")
    for name in ("K1", "K2"):
        k = values[name]
        if k[0, 0] <= 0 or k[1, 1] <= 0 or k[2, 2] != 1.0 or np.any(k[2, :2] != 0) or k[1, 0] != 0:
            raise CalibrationError(f"{path}: field {name!r} is not a pinhole intrinsics matrix "
                                   "[[fx,s,cx],[0,fy,cy],[0,0,1]]")
    r = values["R"]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise CalibrationError(f"{path}: field 'R' is not a rotation matrix")
    if not np.all(np.isfinite(np.concatenate([v.reshape(-1) for v in values.values()]))):
        raise CalibrationError(f"{path}: a field holds a non-finite number")
    return StereoCalibration(
        K1=values["K1"],
        D1=values["D1"],
        K2=values["K2"],
        D2=values["D2"],
        R=r,
        T=t,
        image_size=(int(size[0]), int(size[1])),
    )


#: Largest |R^T R - I| entry and |det R - 1| of a rigid transform's rotation: a measured matrix printed
#: with 5 decimals passes, a scaled, sheared or mirrored one does not.
RIGID_ATOL = 1e-4
#: Largest translation accepted, metres: a bigger one was almost surely written in millimetres.
MAX_TRANSLATION_M = 10.0
#: File suffixes read and written as OpenCV FileStorage (the transform is the node named after it).
_STORAGE_SUFFIXES = (".yml", ".yaml", ".xml")


def check_rigid(m: np.ndarray, where: str) -> np.ndarray:
    """``m`` as a 4x4 float64 rigid transform (rotation, translation in metres), or CalibrationError.

    where: the file and field named in the message, e.g. ``"cam2shelf.yml: cam2shelf"``.
    """
    m = np.asarray(m, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise CalibrationError(f"{where}: expected a 4x4 matrix of finite numbers, got shape {m.shape}")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-9):
        raise CalibrationError(f"{where}: last row must be 0 0 0 1, got {m[3].tolist()}")
    r = m[:3, :3]
    err = float(np.max(np.abs(r.T @ r - np.eye(3))))
    if err > RIGID_ATOL:
        raise CalibrationError(f"{where}: rotation part is not orthonormal (|R^T R - I| up to {err:.2g}, "
                               f"tolerance {RIGID_ATOL}); expected a rigid transform, not a scaled or sheared one")
    det = float(np.linalg.det(r))
    if abs(det - 1.0) > RIGID_ATOL:
        raise CalibrationError(f"{where}: rotation part has determinant {det:+.4f}, expected +1 "
                               "(a mirrored frame: is an axis flipped?)")
    dist = float(np.linalg.norm(m[:3, 3]))
    if dist > MAX_TRANSLATION_M:
        raise CalibrationError(f"{where}: translation {dist:.1f} m is implausible; expected metres "
                               "(millimetres written?)")
    return m


def transform_from_file(path: str | os.PathLike, name: str = "cam2shelf") -> np.ndarray:
    """Read a rigid 4x4 float64 transform ``name`` (e.g. ``cam2shelf``) from a file, checked by :func:`check_rigid`.

    .yml/.yaml/.xml: OpenCV FileStorage with a node ``name`` (as
    :func:`transform_to_yaml` writes); .npy; else a text file of 16 numbers,
    row by row, in any whitespace layout. Raises CalibrationError naming the
    file, the field and what was expected.
    """
    path = Path(path)
    if path.suffix.lower() in _STORAGE_SUFFIXES:
        return check_rigid(_read_storage_node(path, name), f"{path}: field {name!r}")
    try:
        m = np.load(path) if path.suffix == ".npy" else np.loadtxt(path)
    except (OSError, ValueError) as exc:
        raise CalibrationError(f"{path}: cannot read a 4x4 {name} transform ({exc})") from None
    m = np.asarray(m, dtype=np.float64).reshape(-1)
    if m.size != 16 or not np.all(np.isfinite(m)):
        raise CalibrationError(f"{path}: expected 16 finite numbers (a 4x4 {name}), got {m.size}")
    return check_rigid(m.reshape(4, 4), f"{path}: {name}")


def _read_storage_node(path: Path, name: str) -> np.ndarray:
    if not path.is_file():
        raise CalibrationError(f"{path}: no such file (expected the 4x4 {name} transform)")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file ({exc})") from None
    try:
        node = fs.getNode(name)
        if node.empty() or node.isNone():
            raise CalibrationError(f"{path}: field {name!r} is missing")
        m = _read_array(node, path, name)
        return m.reshape(4, 4) if m.size == 16 else m
    finally:
        fs.release()


def transform_to_yaml(path: str | os.PathLike, name: str, m: np.ndarray, **extra: float) -> Path:
    """Write the rigid transform ``m`` (4x4) as node ``name`` of an OpenCV YAML file, atomically.

    extra: numbers stored beside it (e.g. ``reprojection_rms_px``), for the record.
    """
    path = Path(path)
    m = check_rigid(m, f"{path}: {name}")
    with atomic_path(path, suffix=path.suffix or ".yml") as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        try:
            fs.write(name, m)
            for key, value in extra.items():
                fs.write(key, float(value))
        finally:
            fs.release()
    return path
