"""Load a CameraModel from a calibration file, with clear errors and plausibility checks.

Formats read (the field names are matched case-insensitively, so OpenCV's
tutorial output ``Camera_Matrix`` / ``image_Width`` is the same field as
``camera_matrix`` / ``image_width``):

- OpenCV FileStorage (YAML, XML or JSON) as ``cv2.calibrateCamera`` tutorials
  write it: ``image_width``, ``image_height``, ``camera_matrix`` and
  ``distortion_coefficients`` as ``!!opencv-matrix {rows, cols, dt, data}``;
  the tutorial's ``fisheye_model: 1`` is refused (not a pinhole model).
- ROS ``camera_info`` YAML (camera_calibration_parsers): ``{rows, cols, data}``
  matrices, ``distortion_model`` plumb_bob or rational_polynomial.
- ROS 2 ``CameraInfo`` as ``ros2 topic echo`` prints it: ``width``, ``height``,
  ``k``, ``d``, ``distortion_model``.
- Plain lists as Python code writes them (``yaml.safe_dump`` / ``json.dump`` of
  ``K.tolist()``): a 3x3 nested list or 9 numbers.

Every problem is a :class:`CalibrationError` (a ValueError) naming the file
and the field; no parser exception reaches the user. Intrinsics that cannot
belong to the declared image (principal point outside it, a field of view of
170 degrees or more) are errors; suspicious ones (principal point far from the
centre, a very wide or narrow field of view, non-square pixels) are warnings
that name the numbers, returned with the camera by :func:`load_calibration`.

cv2 is imported only when a file is parsed (the camera edge: the pure geometry
never opens a file); PyYAML reads the YAML that OpenCV's own parser cannot
(block-style nested lists).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dynmarker.geometry.camera import CameraModel

#: ROS distortion models we can represent with OpenCV's pinhole model, and the
#: coefficient counts each may have.
ROS_PINHOLE_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,)}

#: Canonical field -> names accepted for it (compared lower-cased).
FIELD_ALIASES: dict[str, tuple[str, ...]] = {
    "image_width": ("image_width", "imagewidth", "width"),
    "image_height": ("image_height", "imageheight", "height"),
    "camera_matrix": ("camera_matrix", "cameramatrix", "k"),
    "distortion_coefficients": (
        "distortion_coefficients",
        "distortioncoefficients",
        "dist_coeffs",
        "distcoeffs",
        "d",
    ),
    "distortion_model": ("distortion_model",),
    "camera_name": ("camera_name",),
    "fisheye_model": ("fisheye_model",),
}

#: A pinhole field of view this wide (or wider) cannot be right: tan(85 deg) is 11.4.
MAX_FOV_DEG = 170.0
#: Beyond these the file is probably wrong (or the lens needs a fisheye model): a warning.
WARN_FOV_DEG = (5.0, 130.0)
#: Principal point further than this fraction of the image size from the centre: a warning.
WARN_PP_OFFSET_FRAC = 0.1
#: ... and this far (within 10 % of the border, or outside): an error.
FATAL_PP_OFFSET_FRAC = 0.4
#: |fx / fy - 1| above this: a warning (pixels are square on nearly every camera).
WARN_ASPECT_DEV = 0.2

_UTF8_BOM = b"\xef\xbb\xbf"
_UTF16_BOMS = (b"\xff\xfe", b"\xfe\xff")
_NON_FINITE = {"nan": math.nan, ".nan": math.nan, "inf": math.inf, ".inf": math.inf}


class CalibrationError(ValueError):
    """A calibration file is missing, unreadable or has a missing/malformed field."""

    def __init__(self, path: str | Path, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = str(path)


@dataclass(frozen=True)
class LoadedCalibration:
    """A camera, the distortion model its coefficients follow, and what looked suspicious."""

    camera: CameraModel
    distortion_model: str
    warnings: tuple[str, ...] = ()

    def describe(self) -> str:
        c = self.camera
        hfov, vfov = field_of_view_deg(c)
        return (
            f"{c.width_px}x{c.height_px} px, fx {c.fx:.1f} fy {c.fy:.1f},"
            f" cx {c.cx:.1f} cy {c.cy:.1f} (field of view {hfov:.0f} x {vfov:.0f} deg),"
            f" {self.distortion_model} distortion ({c.dist.size} coefficients)"
        )


def load_calibration(path: str | Path, name: str | None = None) -> LoadedCalibration:
    """Read any supported calibration file; raises CalibrationError naming the problem."""
    p = Path(path)
    tree = _read_tree(p)
    return _from_tree(tree, p, name)


def load_camera(path: str | Path, name: str | None = None) -> CameraModel:
    """The camera of :func:`load_calibration` (warnings dropped: use that to see them)."""
    return load_calibration(path, name).camera


# The two names older code and tests use; every format goes through one reader now.
load_opencv_yaml = load_camera
load_ros_camera_info = load_camera


# ---------------------------------------------------------------------- reading


def _read_tree(p: Path) -> dict:
    """The file as plain Python data (dict / list / float / int / str)."""
    if not p.exists():
        raise CalibrationError(p, "calibration file not found")
    if p.is_dir():
        raise CalibrationError(p, "is a directory, not a calibration file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise CalibrationError(p, f"cannot read: {exc.strerror or exc}") from None
    if not raw.strip():
        raise CalibrationError(p, "is empty (expected OpenCV or ROS calibration YAML/XML/JSON)")
    if raw.startswith(_UTF8_BOM):
        raise CalibrationError(
            p,
            "starts with a UTF-8 byte-order mark (BOM), which OpenCV's parser refuses;"
            " save it as UTF-8 without BOM",
        )
    if raw.startswith(_UTF16_BOMS):
        raise CalibrationError(p, "is UTF-16 text; save it as UTF-8")
    if b"\x00" in raw:
        first_nul = raw.index(b"\x00")
        raise CalibrationError(
            p, f"contains NUL bytes (first at byte {first_nul}): a binary file, not text"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CalibrationError(p, f"is not UTF-8 text (byte {exc.start})") from None
    head = text.lstrip()
    if head.startswith(("{", "[")):
        try:
            tree = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CalibrationError(
                p, f"not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})"
            ) from None
    else:
        tree = _read_filestorage(p, text, yaml_fallback=not head.startswith("<"))
    if not isinstance(tree, dict):
        raise CalibrationError(p, "expected a mapping of calibration fields at the top level")
    return tree


def _read_filestorage(p: Path, text: str, *, yaml_fallback: bool):
    import cv2  # FileStorage only: a parser, not a detection API

    try:
        fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
        opened = fs.isOpened()
    except (cv2.error, SystemError) as e:
        # OpenCV 5's binding wraps the parser's cv2.error in a SystemError.
        err = e.__cause__ if isinstance(e, SystemError) and e.__cause__ is not None else e
        cv_msg = str(err).strip().split("error:")[-1].strip() or "parse error"
        fs, opened = None, False
    else:
        cv_msg = "parse error"
    if opened:
        try:
            root = fs.root()
            if root.empty() or not root.isMap():
                raise CalibrationError(
                    p, "expected a mapping of calibration fields at the top level"
                )
            return _node_to_python(root)
        finally:
            fs.release()
    if yaml_fallback:
        tree = _read_pyyaml(text)
        if tree is not None:
            return tree
    raise CalibrationError(p, f"not a readable YAML/XML/JSON file ({cv_msg})")


def _read_pyyaml(text: str):
    """Plain YAML (PyYAML) for what OpenCV's parser refuses; None if that fails too."""
    try:
        import yaml
    except ImportError:
        return None
    try:
        # `ros2 topic echo` ends each message with '---': take the first document.
        docs = [d for d in yaml.safe_load_all(text) if d is not None]
    except yaml.YAMLError:
        return None
    return docs[0] if docs else None


def _node_to_python(node):
    if node.isMap():
        return {k: _node_to_python(node.getNode(k)) for k in node.keys()}
    if node.isSeq():
        return [_node_to_python(node.at(i)) for i in range(node.size())]
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    if node.isString():
        return node.string()
    return None


# ---------------------------------------------------------------------- fields


def _fields(tree: dict, p: Path) -> dict[str, object]:
    """Canonical field name -> value, refusing two spellings of one field."""
    by_lower: dict[str, str] = {}
    for key in tree:
        by_lower.setdefault(str(key).lower(), str(key))
    out: dict[str, object] = {}
    for canon, aliases in FIELD_ALIASES.items():
        found = [by_lower[a] for a in aliases if a in by_lower]
        if len(found) > 1:
            raise CalibrationError(p, f"fields {' and '.join(map(repr, found))} both give {canon}")
        if found:
            out[canon] = tree[found[0]]
    return out


def _number(value, p: Path, what: str) -> float:
    if isinstance(value, bool):
        raise CalibrationError(p, f"{what} is {value!r}, not a number")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        s = value.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        if s.lstrip("+-") in _NON_FINITE:
            return sign * _NON_FINITE[s.lstrip("+-")]
        try:
            return float(s)
        except ValueError:
            pass
    raise CalibrationError(p, f"{what} is {value!r}, not a number")


def _int_field(fields: dict, p: Path, key: str) -> int:
    if key not in fields:
        raise CalibrationError(p, f"missing field {key!r}")
    v = _number(fields[key], p, f"field {key!r}")
    if not math.isfinite(v) or v != int(v) or v <= 0:
        raise CalibrationError(p, f"field {key!r} must be a positive integer, got {v:g}")
    return int(v)


def _matrix(value, p: Path, key: str) -> tuple[np.ndarray, tuple[int, int] | None]:
    """The numbers of a matrix field and its declared (rows, cols) if any."""
    shape = None
    if isinstance(value, dict):
        data = {str(k).lower(): v for k, v in value.items()}
        if "data" not in data:
            raise CalibrationError(p, f"missing field '{key}.data'")
        if "rows" in data and "cols" in data:
            r = _number(data["rows"], p, f"field '{key}.rows'")
            c = _number(data["cols"], p, f"field '{key}.cols'")
            shape = (int(r), int(c))
        value, key = data["data"], f"{key}.data"
    if isinstance(value, (int, float, str)) and not isinstance(value, bool):
        value = [value]  # FileStorage gives a one-element sequence as a scalar
    if not isinstance(value, list):
        raise CalibrationError(p, f"field {key!r} must be a list of numbers")
    if value and all(isinstance(row, list) for row in value):
        widths = {len(row) for row in value}
        if len(widths) != 1:
            raise CalibrationError(p, f"field {key!r}: rows of different lengths {sorted(widths)}")
        rows_shape = (len(value), widths.pop())
        if shape is not None and shape != rows_shape:
            raise CalibrationError(
                p,
                f"field {key!r}: rows x cols = {shape[0]} x {shape[1]} but the data is"
                f" {rows_shape[0]} x {rows_shape[1]}",
            )
        shape = rows_shape
        value = [x for row in value for x in row]
    nums = np.array(
        [_number(x, p, f"field {key!r}: item {i}") for i, x in enumerate(value)], np.float64
    )
    if shape is not None and shape[0] * shape[1] != nums.size:
        raise CalibrationError(
            p,
            f"field {key!r}: rows x cols = {shape[0]} x {shape[1]} but data has {nums.size} values",
        )
    return nums, shape


def _check_K(p: Path, key: str, K: np.ndarray, shape) -> np.ndarray:
    if K.size != 9:
        got = f"{shape[0]}x{shape[1]}" if shape else f"{K.size} values"
        raise CalibrationError(p, f"field {key!r} must be 3x3, got {got}")
    K = K.reshape(3, 3)
    if not np.all(np.isfinite(K)):
        raise CalibrationError(p, f"field {key!r} has NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise CalibrationError(
            p, f"field {key!r} is not a camera matrix (need fx, fy > 0 and last row 0 0 1)"
        )
    return K


def _check_dist(p: Path, key: str, d: np.ndarray, model: str | None) -> tuple[np.ndarray, str]:
    d = d.ravel()
    if not np.all(np.isfinite(d)):
        raise CalibrationError(p, f"field {key!r} has NaN or inf")
    if model is not None:
        counts = ROS_PINHOLE_MODELS[model]
        if d.size not in counts:
            raise CalibrationError(
                p,
                f"distortion_model {model} has {' or '.join(map(str, counts))} coefficients"
                f" but {key!r} has {d.size}",
            )
        return d, model
    if d.size == 0:
        return np.zeros(5), "none"
    if d.size not in (4, 5, 8, 12, 14):
        raise CalibrationError(
            p, f"field {key!r} must have 4, 5, 8, 12 or 14 coefficients, got {d.size}"
        )
    # No model named: OpenCV's convention decides from the count (8 coefficients is the
    # rational model k1 k2 p1 p2 k3 k4 k5 k6, ROS rational_polynomial, not plumb_bob).
    names = {4: "plumb_bob", 5: "plumb_bob", 8: "rational_polynomial"}
    return d, names.get(d.size, f"opencv-{d.size}")


def _distortion_model(fields: dict, p: Path) -> str | None:
    if "fisheye_model" in fields and _number(fields["fisheye_model"], p, "fisheye_model") != 0:
        raise CalibrationError(
            p, "is a fisheye calibration (fisheye_model: 1); only pinhole models are supported"
        )
    if "distortion_model" not in fields:
        return None
    model = fields["distortion_model"]
    if not isinstance(model, str) or model not in ROS_PINHOLE_MODELS:
        raise CalibrationError(
            p,
            f"field 'distortion_model' is {model!r}; supported: {', '.join(ROS_PINHOLE_MODELS)}",
        )
    return model


def _from_tree(tree: dict, p: Path, name: str | None) -> LoadedCalibration:
    fields = _fields(tree, p)
    model = _distortion_model(fields, p)
    w = _int_field(fields, p, "image_width")
    h = _int_field(fields, p, "image_height")
    if "camera_matrix" not in fields:
        raise CalibrationError(p, "missing field 'camera_matrix'")
    K = _check_K(p, "camera_matrix", *_matrix(fields["camera_matrix"], p, "camera_matrix"))
    if "distortion_coefficients" not in fields:
        raise CalibrationError(p, "missing field 'distortion_coefficients'")
    d, _ = _matrix(fields["distortion_coefficients"], p, "distortion_coefficients")
    dist, model_name = _check_dist(p, "distortion_coefficients", d, model)
    cam_name = fields.get("camera_name")
    if name is None and isinstance(cam_name, str) and cam_name:
        name = cam_name
    try:
        camera = CameraModel(width_px=w, height_px=h, K=K, dist=dist, name=name or p.stem)
    except ValueError as e:
        raise CalibrationError(p, str(e)) from None
    warnings = plausibility(camera)
    errors = [text for fatal, text in warnings if fatal]
    if errors:
        raise CalibrationError(p, "; ".join(errors))
    return LoadedCalibration(camera, model_name, tuple(text for _, text in warnings))


# ---------------------------------------------------------------------- plausibility


def field_of_view_deg(camera: CameraModel) -> tuple[float, float]:
    """Horizontal and vertical pinhole field of view, degrees."""
    hfov = 2.0 * math.degrees(math.atan(camera.width_px / (2.0 * camera.fx)))
    vfov = 2.0 * math.degrees(math.atan(camera.height_px / (2.0 * camera.fy)))
    return hfov, vfov


def plausibility(camera: CameraModel) -> list[tuple[bool, str]]:
    """(is_fatal, message) for each thing that does not fit a real camera of this size."""
    out: list[tuple[bool, str]] = []
    w, h = camera.width_px, camera.height_px
    cx, cy = camera.cx, camera.cy
    dx, dy = cx - w / 2.0, cy - h / 2.0
    if abs(dx) >= FATAL_PP_OFFSET_FRAC * w or abs(dy) >= FATAL_PP_OFFSET_FRAC * h:
        where = "outside" if not (0.0 < cx < w and 0.0 < cy < h) else "at the edge of"
        hint = ""
        # OpenCV's centre is (w - 1) / 2: 2 cx rounds up to the even size it came from.
        gw, gh = (int(round(2 * v)) + int(round(2 * v)) % 2 for v in (cx, cy))
        if gw > 0 and gh > 0 and abs((gw / w) / (gh / h) - 1.0) < 0.02:
            hint = f"; this K looks made for a {gw}x{gh} image"
        out.append(
            (
                True,
                f"principal point (cx {cx:g}, cy {cy:g}) px is {where} the declared"
                f" {w}x{h} image{hint}",
            )
        )
    elif abs(dx) > WARN_PP_OFFSET_FRAC * w or abs(dy) > WARN_PP_OFFSET_FRAC * h:
        out.append(
            (
                False,
                f"principal point (cx {cx:.1f}, cy {cy:.1f}) is ({dx:+.1f}, {dy:+.1f}) px from"
                f" the centre of the {w}x{h} image (more than"
                f" {WARN_PP_OFFSET_FRAC:.0%} of its size): check the calibration",
            )
        )
    hfov, vfov = field_of_view_deg(camera)
    widest = max(hfov, vfov)
    if widest >= MAX_FOV_DEG:
        out.append(
            (
                True,
                f"fx {camera.fx:g}, fy {camera.fy:g} px give a {hfov:.1f} x {vfov:.1f} deg field"
                f" of view on {w}x{h} px: no pinhole camera sees {MAX_FOV_DEG:.0f} deg or more",
            )
        )
    elif widest > WARN_FOV_DEG[1] or min(hfov, vfov) < WARN_FOV_DEG[0]:
        out.append(
            (
                False,
                f"fx {camera.fx:.1f}, fy {camera.fy:.1f} px give a {hfov:.1f} x {vfov:.1f} deg"
                f" field of view on {w}x{h} px, outside the usual"
                f" {WARN_FOV_DEG[0]:.0f}-{WARN_FOV_DEG[1]:.0f} deg",
            )
        )
    aspect = camera.fx / camera.fy
    if abs(aspect - 1.0) > WARN_ASPECT_DEV:
        out.append(
            (
                False,
                f"fx / fy = {aspect:.2f} (fx {camera.fx:.1f}, fy {camera.fy:.1f}): pixels this far"
                " from square are rare",
            )
        )
    return out
