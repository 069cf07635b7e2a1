"""Load a CameraModel from a calibration file: OpenCV FileStorage or ROS camera_info YAML.

OpenCV (``cv2.calibrateCamera`` tutorials, ``calibration.yml``)::

    %YAML:1.0
    image_width: 640
    image_height: 480
    camera_matrix: !!opencv-matrix {rows: 3, cols: 3, dt: d, data: [...]}
    distortion_coefficients: !!opencv-matrix {rows: 1, cols: 5, dt: d, data: [...]}

ROS ``camera_info`` (camera_calibration_parsers)::

    image_width: 640
    image_height: 480
    camera_matrix: {rows: 3, cols: 3, data: [...]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [...]}

Both are read with ``cv2.FileStorage`` (imported only when a file is loaded,
it is the camera edge: the pure geometry never opens a file). Any problem is a
:class:`CalibrationError` (a ValueError) naming the file and the field.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynmarker.geometry.camera import CameraModel

#: ROS distortion models we can represent with OpenCV's pinhole model.
ROS_PINHOLE_MODELS = ("plumb_bob", "rational_polynomial")


class CalibrationError(ValueError):
    """A calibration file is missing, unreadable or has a missing/malformed field."""

    def __init__(self, path: str | Path, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = str(path)


def load_camera(path: str | Path, name: str | None = None) -> CameraModel:
    """Load OpenCV or ROS calibration YAML (the format is detected from camera_matrix)."""
    fs, p = _open(path)
    try:
        node = fs.getNode("camera_matrix")
        if node.empty():
            raise CalibrationError(p, "missing field 'camera_matrix'")
        if node.isMap() and not node.getNode("data").empty() and node.getNode("dt").empty():
            return _ros(fs, p, name)
        return _opencv(fs, p, name)
    finally:
        fs.release()


def load_opencv_yaml(path: str | Path, name: str | None = None) -> CameraModel:
    """Load an OpenCV FileStorage calibration (YAML, XML or JSON)."""
    fs, p = _open(path)
    try:
        return _opencv(fs, p, name)
    finally:
        fs.release()


def load_ros_camera_info(path: str | Path, name: str | None = None) -> CameraModel:
    """Load a ROS camera_info YAML (plumb_bob or rational_polynomial)."""
    fs, p = _open(path)
    try:
        return _ros(fs, p, name)
    finally:
        fs.release()


def _open(path: str | Path):
    import cv2  # FileStorage only: a parser, not a detection API

    p = Path(path)
    if not p.is_file():
        raise CalibrationError(p, "calibration file not found")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as e:
        # OpenCV 5's binding wraps the parser's cv2.error in a SystemError.
        err = e.__cause__ if isinstance(e, SystemError) and e.__cause__ is not None else e
        text = str(err).strip()
        msg = text.split("error:")[-1].strip() if text else "parse error"
        raise CalibrationError(p, f"not a readable YAML/XML/JSON file ({msg})") from None
    if not fs.isOpened():
        raise CalibrationError(p, "not a readable YAML/XML/JSON file")
    if fs.root().empty() or not fs.root().isMap():
        fs.release()
        raise CalibrationError(p, "expected a mapping of calibration fields at the top level")
    return fs, p


def _int_field(fs, p: Path, key: str) -> int:
    node = fs.getNode(key)
    if node.empty():
        raise CalibrationError(p, f"missing field {key!r}")
    if not (node.isInt() or node.isReal()):
        raise CalibrationError(p, f"field {key!r} must be a number")
    v = node.real()
    if v != int(v) or v <= 0:
        raise CalibrationError(p, f"field {key!r} must be a positive integer, got {v:g}")
    return int(v)


def _seq_numbers(node, p: Path, key: str) -> np.ndarray:
    if not node.isSeq():
        raise CalibrationError(p, f"field {key!r} must be a list of numbers")
    out = []
    for i in range(node.size()):
        item = node.at(i)
        if not (item.isInt() or item.isReal()):
            raise CalibrationError(p, f"field {key!r}: item {i} is not a number")
        out.append(item.real())
    return np.array(out, dtype=np.float64)


def _check_K(p: Path, key: str, K: np.ndarray) -> np.ndarray:
    if K.size != 9:
        raise CalibrationError(p, f"field {key!r} must be 3x3, got {K.size} values")
    K = K.reshape(3, 3)
    if not np.all(np.isfinite(K)):
        raise CalibrationError(p, f"field {key!r} has NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise CalibrationError(
            p, f"field {key!r} is not a camera matrix (need fx, fy > 0 and last row 0 0 1)"
        )
    return K


def _check_dist(p: Path, key: str, d: np.ndarray) -> np.ndarray:
    d = d.ravel()
    if d.size not in (4, 5, 8, 12, 14):
        raise CalibrationError(
            p, f"field {key!r} must have 4, 5, 8, 12 or 14 coefficients, got {d.size}"
        )
    if not np.all(np.isfinite(d)):
        raise CalibrationError(p, f"field {key!r} has NaN or inf")
    return d


def _make(p: Path, w: int, h: int, K: np.ndarray, dist: np.ndarray, name: str | None):
    try:
        return CameraModel(width_px=w, height_px=h, K=K, dist=dist, name=name or p.stem)
    except ValueError as e:
        raise CalibrationError(p, str(e)) from None


def _opencv(fs, p: Path, name: str | None) -> CameraModel:
    w = _int_field(fs, p, "image_width")
    h = _int_field(fs, p, "image_height")
    K_node = fs.getNode("camera_matrix")
    if K_node.empty():
        raise CalibrationError(p, "missing field 'camera_matrix'")
    K = K_node.mat()
    if K is None:
        raise CalibrationError(p, "field 'camera_matrix' is not an opencv-matrix")
    K = _check_K(p, "camera_matrix", np.asarray(K, dtype=np.float64))
    d_node = fs.getNode("distortion_coefficients")
    if d_node.empty():
        raise CalibrationError(p, "missing field 'distortion_coefficients'")
    d = d_node.mat()
    if d is None:
        raise CalibrationError(p, "field 'distortion_coefficients' is not an opencv-matrix")
    dist = _check_dist(p, "distortion_coefficients", np.asarray(d, dtype=np.float64))
    return _make(p, w, h, K, dist, name)


def _ros_matrix(fs, p: Path, key: str) -> np.ndarray:
    node = fs.getNode(key)
    if node.empty():
        raise CalibrationError(p, f"missing field {key!r}")
    if not node.isMap():
        raise CalibrationError(p, f"field {key!r} must be a mapping with rows, cols, data")
    data_node = node.getNode("data")
    if data_node.empty():
        raise CalibrationError(p, f"missing field '{key}.data'")
    data = _seq_numbers(data_node, p, f"{key}.data")
    rows, cols = node.getNode("rows"), node.getNode("cols")
    if not rows.empty() and not cols.empty():
        r, c = int(rows.real()), int(cols.real())
        if r * c != data.size:
            raise CalibrationError(
                p, f"field '{key}': rows x cols = {r} x {c} but data has {data.size} values"
            )
    return data


def _ros(fs, p: Path, name: str | None) -> CameraModel:
    w = _int_field(fs, p, "image_width")
    h = _int_field(fs, p, "image_height")
    K = _check_K(p, "camera_matrix", _ros_matrix(fs, p, "camera_matrix"))
    model_node = fs.getNode("distortion_model")
    model = "plumb_bob" if model_node.empty() else model_node.string()
    if model not in ROS_PINHOLE_MODELS:
        raise CalibrationError(
            p,
            f"field 'distortion_model' is {model!r}; supported: {', '.join(ROS_PINHOLE_MODELS)}",
        )
    dist = _check_dist(p, "distortion_coefficients", _ros_matrix(fs, p, "distortion_coefficients"))
    cam_name = fs.getNode("camera_name")
    if name is None and not cam_name.empty() and cam_name.isString():
        name = cam_name.string()
    return _make(p, w, h, K, dist, name)
