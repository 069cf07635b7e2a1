"""Camera pose and PBVS velocity to MAVLink fields, for ArduPilot and PX4. Pure numpy.

No pymavlink here: this module turns a detection into the numbers the two
autopilots expect, and ``mavlink.py`` only packs them. Frames:

- camera frame (OpenCV): x right in the image, y down in the image, z along
  the optical axis;
- body frame FRD: x forward, y right, z down (the vehicle's own axes);
- local NED: the autopilot's local frame, x north, y east, z down, origin at
  its EKF origin;
- heading frame: body frame with roll and pitch removed (x forward along the
  heading, horizontal; z down). Both autopilots read *body* velocity
  setpoints (``MAV_FRAME_BODY_NED`` / ``MAV_FRAME_BODY_OFFSET_NED``) in this
  frame: rotated by the vehicle's yaw only.

What each autopilot reads (checked against their sources):

- ArduPilot (``AC_PrecLand_MAVLink``): ``frame = MAV_FRAME_BODY_FRD``; with
  ``position_valid = 1`` it uses (x, y, z) / distance as the line of sight in
  body FRD and needs ``distance > 0``; otherwise it rebuilds the line of sight
  as (-tan(angle_y), tan(angle_x), 1). It adds the camera offset itself
  (``PLND_CAM_POS``), so x, y, z here are measured from the camera.
- PX4 (``MavlinkReceiver::handle_message_landing_target``): only
  ``position_valid = 1`` with ``frame = MAV_FRAME_LOCAL_NED``, and x, y, z are
  the target's *absolute* position in local NED (they become ``x_abs`` ...),
  so we add the vehicle's local position and rotate by its attitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from dynmarker.geometry.transforms import rot_x, rot_y, rot_z

# MAVLink enum values, repeated here so this module needs no pymavlink import.
# mavlink.py checks them against pymavlink's own at import time.
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9
MAV_FRAME_BODY_FRD = 12
LANDING_TARGET_TYPE_VISION_FIDUCIAL = 2

# POSITION_TARGET_TYPEMASK bits: a set bit means "ignore this field".
_IGNORE_POSITION = 1 | 2 | 4
_IGNORE_ACCEL = 64 | 128 | 256
_IGNORE_YAW = 1024
_IGNORE_YAW_RATE = 2048
#: Velocity and yaw rate used; position, acceleration and yaw ignored.
TYPE_MASK_VELOCITY_YAW_RATE = _IGNORE_POSITION | _IGNORE_ACCEL | _IGNORE_YAW
#: Velocity only.
TYPE_MASK_VELOCITY = TYPE_MASK_VELOCITY_YAW_RATE | _IGNORE_YAW_RATE

AUTOPILOTS = ("ardupilot", "px4")

#: Downward camera, top of the image towards the vehicle's nose: image right is
#: body right, image down is body backwards, the optical axis is body down.
R_BODY_CAM_DOWNWARD = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _vec3(name: str, v: np.ndarray) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).ravel()
    if a.shape != (3,):
        raise ValueError(f"{name}: expected shape (3,), got {np.shape(v)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: not finite: {a.tolist()}")
    return a


def _T(name: str, T: np.ndarray) -> np.ndarray:
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"{name}: expected shape (4, 4), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: not finite")
    return a


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the vehicle: ``p_body = R_body_cam @ p_cam + t_body_cam_m``."""

    R_body_cam: np.ndarray = field(default_factory=lambda: R_BODY_CAM_DOWNWARD.copy())
    t_body_cam_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        R = np.asarray(self.R_body_cam, dtype=np.float64)
        if R.shape != (3, 3):
            raise ValueError(f"R_body_cam: expected shape (3, 3), got {R.shape}")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("R_body_cam is not a rotation matrix")
        object.__setattr__(self, "R_body_cam", R)
        object.__setattr__(self, "t_body_cam_m", _vec3("t_body_cam_m", self.t_body_cam_m))

    @classmethod
    def downward(
        cls, image_top_yaw_deg: float = 0.0, t_body_cam_m: tuple[float, float, float] = (0, 0, 0)
    ) -> CameraMount:
        """A downward camera whose image top points ``image_top_yaw_deg`` clockwise
        (seen from above) from the nose: 0 = nose, 90 = right side."""
        R = rot_z(math.radians(image_top_yaw_deg)) @ R_BODY_CAM_DOWNWARD
        return cls(R_body_cam=R, t_body_cam_m=np.asarray(t_body_cam_m, dtype=np.float64))


@dataclass(frozen=True)
class VehicleAttitude:
    """Vehicle attitude and local position from telemetry (ATTITUDE, LOCAL_POSITION_NED)."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    position_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("roll_rad", "pitch_rad", "yaw_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} is not finite: {getattr(self, name)}")
        object.__setattr__(self, "position_ned_m", _vec3("position_ned_m", self.position_ned_m))

    @property
    def R_ned_body(self) -> np.ndarray:
        """Body FRD to local NED: aerospace Z-Y-X (yaw, pitch, roll) Euler angles."""
        return R_ned_body_from_euler(self.roll_rad, self.pitch_rad, self.yaw_rad)


def R_ned_body_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """R_ned_body (3, 3) = Rz(yaw) · Ry(pitch) · Rx(roll), as MAVLink's ATTITUDE defines them."""
    return rot_z(yaw_rad) @ rot_y(pitch_rad) @ rot_x(roll_rad)


def quaternion_wxyz_from_R(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w ≥ 0, of a rotation matrix (3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3):
        raise ValueError(f"R: expected shape (3, 3), got {R.shape}")
    # Shepperd's method: branch on the largest diagonal term for stability.
    tr = float(np.trace(R))
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    qa = np.array(q, dtype=np.float64)
    qa /= np.linalg.norm(qa)
    return qa if qa[0] >= 0 else -qa


def R_from_quaternion_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion (w, x, y, z); normalised first."""
    q = np.asarray(q_wxyz, dtype=np.float64).ravel()
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise ValueError(f"q_wxyz: expected a non-zero finite (4,) quaternion, got {q}")
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


#: q sent when the marker's orientation is not measured (WhyCon: yaw unobservable).
#: All zeros is not a rotation, so no receiver can mistake it for one.
Q_UNKNOWN = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LandingTargetFields:
    """The fields of one MAVLink LANDING_TARGET (id 149), MAVLink 2 extensions included."""

    time_usec: int
    frame: int
    angle_x_rad: float
    angle_y_rad: float
    distance_m: float
    x_m: float
    y_m: float
    z_m: float
    q_wxyz: tuple[float, float, float, float]
    position_valid: int = 1
    type: int = LANDING_TARGET_TYPE_VISION_FIDUCIAL
    target_num: int = 0
    size_x_rad: float = 0.0
    size_y_rad: float = 0.0


def target_in_camera_m(T_cam_marker: np.ndarray) -> np.ndarray:
    """Marker origin (screen centre) in the camera frame, metres, shape (3,)."""
    return _T("T_cam_marker", T_cam_marker)[:3, 3].copy()


def target_in_body_frd_m(T_cam_marker: np.ndarray, mount: CameraMount) -> np.ndarray:
    """Marker origin seen from the *camera*, in body FRD axes, metres, shape (3,).

    The camera's lever arm is not added: this is the line of sight ArduPilot wants.
    """
    return mount.R_body_cam @ target_in_camera_m(T_cam_marker)


def body_angles_rad(p_body_m: np.ndarray) -> tuple[float, float]:
    """(angle_x, angle_y) such that ArduPilot's (-tan(angle_y), tan(angle_x), 1)
    points along ``p_body_m``: angle_x is the offset to the right, angle_y the
    offset backwards (image x and image y for the default mount)."""
    x, y, z = _vec3("p_body_m", p_body_m)
    if z <= 0:
        raise ValueError(f"target is not below the camera (body z = {z:.3f} m); no angles")
    return math.atan2(y, z), math.atan2(-x, z)


def _size_rad(distance_m: float, size_m: float | None) -> float:
    if size_m is None or distance_m <= 0:
        return 0.0
    return 2.0 * math.atan2(size_m / 2.0, distance_m)


def _landing_target(
    t_capture_us: int,
    frame: int,
    p_sight_body_m: np.ndarray,
    p_target_m: np.ndarray,
    R_frame_marker: np.ndarray | None,
    target_size_m: float | None,
) -> LandingTargetFields:
    """The fields both autopilots share: angles and distance from the line of sight
    (body axes), position and orientation in the message's ``frame``; a None
    rotation (yaw not observable) is sent as the 'unknown' quaternion."""
    distance_m = float(np.linalg.norm(p_sight_body_m))
    angle_x, angle_y = body_angles_rad(p_sight_body_m)
    q = Q_UNKNOWN if R_frame_marker is None else tuple(quaternion_wxyz_from_R(R_frame_marker))
    size = _size_rad(distance_m, target_size_m)
    return LandingTargetFields(
        time_usec=int(t_capture_us),
        frame=frame,
        angle_x_rad=angle_x,
        angle_y_rad=angle_y,
        distance_m=distance_m,
        x_m=float(p_target_m[0]),
        y_m=float(p_target_m[1]),
        z_m=float(p_target_m[2]),
        q_wxyz=q,  # type: ignore[arg-type]
        size_x_rad=size,
        size_y_rad=size,
    )


def ardupilot_landing_target(
    T_cam_marker: np.ndarray,
    t_capture_us: int,
    mount: CameraMount,
    *,
    yaw_observable: bool = True,
    target_size_m: float | None = None,
) -> LandingTargetFields:
    """LANDING_TARGET in MAV_FRAME_BODY_FRD with position_valid = 1 (and the angles too)."""
    p_body = target_in_body_frd_m(T_cam_marker, mount)
    if float(np.linalg.norm(p_body)) <= 0:
        raise ValueError("target at zero distance")
    R = mount.R_body_cam @ _T("T", T_cam_marker)[:3, :3] if yaw_observable else None
    return _landing_target(t_capture_us, MAV_FRAME_BODY_FRD, p_body, p_body, R, target_size_m)


def px4_landing_target(
    T_cam_marker: np.ndarray,
    t_capture_us: int,
    mount: CameraMount,
    attitude: VehicleAttitude,
    *,
    yaw_observable: bool = True,
    target_size_m: float | None = None,
) -> LandingTargetFields:
    """LANDING_TARGET in MAV_FRAME_LOCAL_NED: the target's absolute local position.

    ``attitude`` should be the vehicle's state at the frame's capture time
    (the closest telemetry sample): p_target_ned = p_vehicle_ned +
    R_ned_body · (t_body_cam + R_body_cam · t_cam_marker).
    """
    T = _T("T_cam_marker", T_cam_marker)
    R_ned_body = attitude.R_ned_body
    p_cam_body = mount.R_body_cam @ T[:3, 3]  # line of sight from the camera, body axes
    p_target_ned = attitude.position_ned_m + R_ned_body @ (mount.t_body_cam_m + p_cam_body)
    R = R_ned_body @ mount.R_body_cam @ T[:3, :3] if yaw_observable else None
    return _landing_target(
        t_capture_us, MAV_FRAME_LOCAL_NED, p_cam_body, p_target_ned, R, target_size_m
    )


@dataclass(frozen=True)
class VelocitySetpoint:
    """The fields of one SET_POSITION_TARGET_LOCAL_NED velocity setpoint (heading frame)."""

    coordinate_frame: int
    type_mask: int
    vx_mps: float
    vy_mps: float
    vz_mps: float
    yaw_rate_radps: float = 0.0

    @property
    def is_hover(self) -> bool:
        return self.vx_mps == 0.0 and self.vy_mps == 0.0 and self.vz_mps == 0.0


def body_velocity_frame(autopilot: str) -> int:
    """The body velocity frame each autopilot documents for SET_POSITION_TARGET_LOCAL_NED.

    ArduPilot Copter (guided): MAV_FRAME_BODY_OFFSET_NED, velocity relative to
    the current heading. PX4 (offboard): MAV_FRAME_BODY_NED, the body frame
    it lists as supported (also rotated by yaw only).
    """
    if autopilot == "ardupilot":
        return MAV_FRAME_BODY_OFFSET_NED
    if autopilot == "px4":
        return MAV_FRAME_BODY_NED
    raise ValueError(f"unknown autopilot {autopilot!r}; known: {', '.join(AUTOPILOTS)}")


def hover_setpoint(autopilot: str) -> VelocitySetpoint:
    """Zero velocity and zero yaw rate: the vehicle holds where it is."""
    return VelocitySetpoint(
        body_velocity_frame(autopilot), TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0
    )


def velocity_setpoint(
    v_cam_mps: np.ndarray,
    mount: CameraMount,
    autopilot: str,
    *,
    omega_cam_radps: np.ndarray | None = None,
    roll_rad: float = 0.0,
    pitch_rad: float = 0.0,
    max_speed_mps: float | None = None,
) -> VelocitySetpoint:
    """PBVS linear velocity of the camera (camera frame, m/s) to a body velocity setpoint.

    The velocity is rotated into body FRD by the mount, then levelled with
    the vehicle's roll and pitch (telemetry; 0 when unknown) into the heading
    frame both autopilots read. ``omega_cam_radps`` (3,) is the PBVS angular
    rate in the camera frame; its component about the heading frame's down
    axis is the yaw rate (positive clockwise from above). None means the
    estimate has no yaw (WhyCon): the yaw rate is not commanded.
    ``max_speed_mps`` clamps the norm (the PBVS saturates already; this is a
    last guard at the vehicle edge).
    """
    v_cam = _vec3("v_cam_mps", v_cam_mps)
    v_body = mount.R_body_cam @ v_cam
    R_level = rot_y(pitch_rad) @ rot_x(roll_rad)  # body FRD -> heading frame
    v_heading = R_level @ v_body
    if max_speed_mps is not None:
        speed = float(np.linalg.norm(v_heading))
        if speed > max_speed_mps > 0:
            v_heading = v_heading * (max_speed_mps / speed)
    frame = body_velocity_frame(autopilot)
    if omega_cam_radps is None:
        return VelocitySetpoint(frame, TYPE_MASK_VELOCITY, *map(float, v_heading))
    w_body = R_level @ mount.R_body_cam @ _vec3("omega_cam_radps", omega_cam_radps)
    return VelocitySetpoint(
        frame, TYPE_MASK_VELOCITY_YAW_RATE, *map(float, v_heading), yaw_rate_radps=float(w_body[2])
    )
