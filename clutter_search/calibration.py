"""Stereo calibration files: OpenCV FileStorage YAML with K1, D1, K2, D2, R, T, image_size.

Used by the simulated and the real Bumblebee2 and by replays. The reader
validates every field once and raises :class:`CalibrationError` naming the
file and the field.
"""

from __future__ import annotations

import io
import math
import os
import tokenize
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


#: Most elements of a matrix or sequence node read (a 4x4 transform has 16): larger sizes are refused before
#: anything is read, so a file saying ``rows: 1000000000`` costs nothing.
MAX_NODE_ELEMENTS = 64
#: One-channel element types of an opencv-matrix (``dt``).
_MATRIX_DTYPES = ("u", "c", "w", "s", "i", "f", "d")


def _read_array(node: cv2.FileNode, path: Path, name: str) -> np.ndarray:
    """A FileStorage node as float64 array: an opencv-matrix (rows x cols) or a flat number sequence.

    The matrix is read field by field, not with ``FileNode.mat()``: OpenCV 5.1's mat() writes past its
    buffer on a matrix without ``cols`` (the process then aborts in malloc), and allocates whatever
    ``rows`` x ``cols`` asks for.
    """
    if node.isSeq():
        return np.array(_read_numbers(node, f"{path}: field {name!r}"), np.float64)
    if not node.isMap():
        raise CalibrationError(f"{path}: field {name!r} must be an opencv-matrix or a number sequence")
    where = f"{path}: field {name!r}: opencv-matrix"
    rows, cols = (_read_size(node.getNode(key), f"{where} {key}") for key in ("rows", "cols"))
    if _read_string(node.getNode("dt")) not in _MATRIX_DTYPES:
        raise CalibrationError(f"{where} dt must be one of {', '.join(_MATRIX_DTYPES)} (one channel)")
    data = node.getNode("data")
    if not data.isSeq():
        raise CalibrationError(f"{where} data must be a sequence of {rows}x{cols} numbers")
    values = _read_numbers(data, f"{where} data")
    if len(values) != rows * cols:
        raise CalibrationError(f"{where} data must hold rows x cols = {rows * cols} numbers, got {len(values)}")
    return np.array(values, np.float64).reshape(rows, cols)


def _read_string(node: cv2.FileNode) -> str | None:
    """A string node's text; None for any other node or a string that is not UTF-8."""
    try:
        return node.string() if node.isString() else None
    except UnicodeDecodeError:
        return None


def _read_size(node: cv2.FileNode, where: str) -> int:
    """A matrix's rows or cols. where: the file, field and part, for the message."""
    if not node.isInt() or not 1 <= node.real() <= MAX_NODE_ELEMENTS:
        raise CalibrationError(f"{where} must be an integer in [1, {MAX_NODE_ELEMENTS}]")
    return int(node.real())


def _read_numbers(node: cv2.FileNode, where: str) -> list[float]:
    """The numbers of a sequence node of at most MAX_NODE_ELEMENTS. where: as for :func:`_read_size`."""
    if node.size() > MAX_NODE_ELEMENTS:
        raise CalibrationError(f"{where} must hold at most {MAX_NODE_ELEMENTS} numbers, got {node.size()}")
    items = [node.at(i) for i in range(node.size())]
    if not all(item.isReal() or item.isInt() for item in items):
        raise CalibrationError(f"{where} must hold numbers only")
    return [item.real() for item in items]


def calibration_from_yaml(path: str | os.PathLike) -> StereoCalibration:
    """Read and validate a calibration written by :func:`calibration_to_yaml`
    (or by OpenCV's stereoCalibrate tooling with the same node names)."""
    path = Path(path)
    fs = _open_storage(path, "calibration file")
    try:
        values = {name: _read_field(fs, path, name) for name in (*_MATRICES, *_VECTORS, "image_size")}
    finally:
        fs.release()
    for name, value in values.items():
        if not np.all(np.isfinite(value)):
            raise CalibrationError(f"{path}: field {name!r} holds a non-finite number")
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
    data = _read_small(path, f"the 4x4 {name} transform")
    if not data.strip():
        raise CalibrationError(f"{path}: empty file; expected 16 numbers (a 4x4 {name})")
    try:
        m = _npy_16_numbers(data) if path.suffix == ".npy" else np.loadtxt(io.BytesIO(data), ndmin=1)
    except ValueError as exc:
        raise CalibrationError(f"{path}: cannot read a 4x4 {name} transform ({str(exc)[:120]})") from None
    m = np.asarray(m, dtype=np.float64).reshape(-1)
    if m.size != 16 or not np.all(np.isfinite(m)):
        raise CalibrationError(f"{path}: expected 16 finite numbers (a 4x4 {name}), got {m.size}")
    return check_rigid(m.reshape(4, 4), f"{path}: {name}")


#: Largest transform or calibration file read, bytes: a few hundred suffice; a bigger one is not one of them.
MAX_FILE_BYTES = 1 << 20


def _check_size(path: Path, what: str) -> None:
    """CalibrationError if ``path`` cannot be looked up or holds more than MAX_FILE_BYTES."""
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None
    if size > MAX_FILE_BYTES:
        raise CalibrationError(f"{path}: {size} bytes, more than {MAX_FILE_BYTES}; expected {what}")


def _read_small(path: Path, what: str) -> bytes:
    """The bytes of ``path`` (at most MAX_FILE_BYTES), or CalibrationError."""
    _check_size(path, what)
    try:
        return path.read_bytes()
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot read {what} ({exc.strerror or exc})") from None


_NPY_HEADER_READERS = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0}


def _npy_16_numbers(data: bytes) -> np.ndarray:
    """The array of a .npy file's bytes if it holds 16 numbers, else ValueError.

    The header is checked before the data is read: its shape could ask numpy for any amount of memory,
    and numpy's header parser fails with SyntaxError, EOFError or a tokenizer error as well as ValueError.
    """
    fh = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(fh)
        if version not in _NPY_HEADER_READERS:
            raise ValueError(f".npy format version {version}, expected one of {sorted(_NPY_HEADER_READERS)}")
        shape, _, dtype = _NPY_HEADER_READERS[version](fh)
    except (ValueError, SyntaxError, EOFError, TypeError, tokenize.TokenError) as exc:
        raise ValueError(f"not a .npy array ({exc})") from None
    if dtype.kind not in "biuf" or math.prod(shape) != 16:
        raise ValueError(f"expected 16 numbers, got shape {shape} of {dtype}")
    fh.seek(0)
    return np.load(fh, allow_pickle=False)


def _read_storage_node(path: Path, name: str) -> np.ndarray:
    fs = _open_storage(path, f"file (expected the 4x4 {name} transform)")
    try:
        m = _read_field(fs, path, name)
        return m.reshape(4, 4) if m.size == 16 else m
    finally:
        fs.release()


def _open_storage(path: Path, what: str) -> cv2.FileStorage:
    """``path`` opened for reading as OpenCV FileStorage, or CalibrationError. what: "no such <what>"."""
    if not path.is_file():
        raise CalibrationError(f"{path}: no such {what}")
    _check_size(path, f"a {what}")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # OpenCV's parser raises SystemError on some syntax errors
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file ({exc})") from None
    if not fs.isOpened():
        raise CalibrationError(f"{path}: not a readable OpenCV FileStorage file")
    return fs


def _read_field(fs: cv2.FileStorage, path: Path, name: str) -> np.ndarray:
    """Top-level node ``name`` as a float64 array (see :func:`_read_array`), or CalibrationError."""
    try:
        node = fs.getNode(name)
    except cv2.error:  # the file's top level is not a map of named nodes (a bare sequence, a scalar)
        raise CalibrationError(f"{path}: expected named fields at the top level (looking for {name!r})") from None
    if node.empty() or node.isNone():
        raise CalibrationError(f"{path}: field {name!r} is missing")
    return _read_array(node, path, name)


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
