"""``dynmarker-station run``: a real camera, a display and a vehicle.

    dynmarker-station run --camera 0 --calibration cam.yaml --vehicle none
    dynmarker-station run --camera rtsp://192.168.0.10:8554/cam --calibration cam.yaml \\
        --vehicle mavlink:udpout:127.0.0.1:14550 --autopilot px4 --control landing-target
    dynmarker-station run --camera runs/flight-1/            # replay a recorded run

Per camera frame: the newest frame (capture time = arrival − video latency)
goes through the station pipeline (perception → a(t) timeline → marker
controller → landing logic + PBVS, ``dynmarker.station.pipeline``); marker changes go
to the display; the pose and the velocity go to the vehicle link, which
sends only what ``--control`` asked for (default: nothing that moves the
vehicle). A camera that fails to open is an error before anything is sent;
one that stops mid-run puts the vehicle link in its safe state (hover
setpoints, no more LANDING_TARGET, a STATUSTEXT), holds it for
``--safe-hold-s`` and exits non-zero.

Displays: ``web`` serves the display page and waits for a tablet to connect
(needs the station server, ``dynmarker.transports.server``); ``static``
is a marker that is already there and never changes (printed, or a video
of one); a replay uses the recorded display timeline.

With ``--record DIR`` the run's frames, display timeline and per-frame
results are written (``dynmarker.station.recording``); ``--camera DIR`` replays them
through the same pipeline with the recorded times and reports whether every
detection and command was reproduced.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from dynmarker.cameras.capture import (
    CameraError,
    CameraOpenError,
    CameraReader,
    CameraStoppedError,
    parse_camera_source,
)
from dynmarker.cameras.replay import RecordedRun, ReplayCamera, is_run_folder
from dynmarker.geometry.camera import CameraModel
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.station.recording import RunRecorder, jsonable
from dynmarker.station.search_options import add_search_arguments, landing_options
from dynmarker.vehicles import landing_target as lt
from dynmarker.vehicles.base import CONTROL_MODES, TargetObservation, VelocityCommand

log = logging.getLogger("dynmarker.run")

PROG = "dynmarker-station run"
EXIT_USAGE = 2
EXIT_CAMERA = 3
EXIT_VEHICLE = 4
EXIT_REPLAY_MISMATCH = 5

#: Body FRD (x forward, y right, z down) to the pipeline's body FLU (z up).
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])


class RunError(Exception):
    """A problem the user must fix; the message says what. Carries the exit code."""

    def __init__(self, message: str, code: int = EXIT_USAGE) -> None:
        super().__init__(message)
        self.code = code


# ----------------------------------------------------------------------------- CLI


def _xyz(text: str) -> tuple[float, float, float]:
    try:
        parts = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}") from None
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z in metres, got {text!r}")
    return parts[0], parts[1], parts[2]


def _vehicle_arg(text: str) -> str:
    if text in ("none", "sim") or (text.startswith("mavlink:") and len(text) > len("mavlink:")):
        return text
    raise argparse.ArgumentTypeError(
        f"--vehicle must be none, sim or mavlink:<connection> (e.g. "
        f"mavlink:udpout:127.0.0.1:14550, mavlink:/dev/ttyACM0,57600), got {text!r}"
    )


AUTO_LATENCY_START_MS = 100.0


def _latency_arg(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected milliseconds or 'auto', got {text!r}") from None
    if not 0 <= v < 10_000:
        raise argparse.ArgumentTypeError(f"video latency must be in [0, 10000) ms, got {v}")
    return v


def _latency_ms(args) -> float:
    v = args.video_latency_ms
    return AUTO_LATENCY_START_MS if v == "auto" else float(v)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--camera",
        required=True,
        metavar="SRC",
        help="device index (0), video file, rtsp:// or http:// URL, GStreamer pipeline"
        " (contains '!'), or a recorded run folder to replay",
    )
    p.add_argument(
        "--calibration",
        metavar="FILE",
        help="OpenCV or ROS camera_info calibration YAML (a replay uses the recorded one"
        " when omitted)",
    )
    p.add_argument(
        "--vehicle",
        type=_vehicle_arg,
        default=None,
        metavar="VEHICLE",
        help="none (perception and marker control only), sim (dry run: compute every"
        " message, send none), or mavlink:<pymavlink connection string>. Default none;"
        " a replay defaults to the recorded one, but never reconnects to a real vehicle"
        " unless given explicitly (mavlink recordings replay as sim)",
    )
    p.add_argument(
        "--autopilot", choices=lt.AUTOPILOTS, default=None, help="default ardupilot (or recorded)"
    )
    p.add_argument(
        "--control",
        choices=CONTROL_MODES,
        default=None,
        help="what may be sent to the vehicle: none (default: nothing that moves it),"
        " landing-target (LANDING_TARGET for the autopilot's precision landing) or"
        " velocity (SET_POSITION_TARGET_LOCAL_NED body velocity from the PBVS)",
    )
    p.add_argument(
        "--record",
        metavar="DIR",
        help="record frames, display timeline and results into DIR (must not hold a"
        " recording yet; '{t}' in DIR becomes the UTC start time, e.g. runs/flight-{t})",
    )
    p.add_argument(
        "--display",
        choices=("web", "static"),
        default="web",
        help="web: serve the display page and drive a tablet (default); static: a fixed"
        " marker that is already there (printed, or in a video)",
    )
    p.add_argument("--host", default="127.0.0.1", help="web display: bind address")
    p.add_argument("--port", type=int, default=8080, help="web display: port (0: any free one)")
    p.add_argument(
        "--token",
        default=None,
        help="web display: access token displays must present (default: $DYNMARKER_TOKEN,"
        " else a fresh random one, printed in the display URL)",
    )
    p.add_argument(
        "--allow-insecure-bind",
        action="store_true",
        help="web display: allow listening beyond loopback without a token (not advised)",
    )
    p.add_argument(
        "--display-timeout-s",
        type=float,
        default=600.0,
        help="web display: how long to wait for a display to connect",
    )
    p.add_argument("--no-qr", action="store_true", help="web display: do not print the QR code")
    p.add_argument(
        "--public-address",
        metavar="HOST[:PORT]",
        default=None,
        help="web display: where tablets reach the station, for the printed URL and QR"
        " code (e.g. behind Docker's published port); default: this machine's address",
    )
    p.add_argument(
        "--screen",
        default="tablet",
        help="static display: screen preset (laptop, tablet, phone, paper-13.1);"
        " a web display reports its own geometry",
    )
    p.add_argument(
        "--marker",
        choices=("whycon", "aruco"),
        default="whycon",
        help="static display: which family the fixed marker is",
    )
    p.add_argument(
        "--dictionary",
        default=None,
        metavar="NAME|FILE",
        help="ArUco dictionary of the boards: any OpenCV predefined one (DICT_4X4_100,"
        " the default; DICT_ARUCO_ORIGINAL; DICT_APRILTAG_16h5, _25h9, _36h10, _36h11; ...)"
        " or a custom dictionary file as OpenCV's Dictionary.writeDictionary writes it"
        " (static display only)",
    )
    p.add_argument(
        "--video-latency-ms",
        type=_latency_arg,
        default=0.0,
        metavar="MS|auto",
        help="camera-to-station video latency; capture time = arrival - latency. 'auto'"
        f" starts at {AUTO_LATENCY_START_MS:.0f} ms and measures it from the marker changes"
        " (first frame naming a new config minus its presented time)",
    )
    p.add_argument(
        "--pace",
        choices=("realtime", "fast"),
        default="realtime",
        help="video files: realtime plays at the file's frame rate like a camera (newest"
        " frame wins); fast hands every frame to perception as fast as it goes",
    )
    p.add_argument(
        "--camera-yaw-deg",
        type=float,
        default=0.0,
        help="downward camera: image top this many degrees clockwise from the nose",
    )
    p.add_argument(
        "--camera-offset-m",
        type=_xyz,
        default=(0.0, 0.0, 0.0),
        metavar="X,Y,Z",
        help="camera position in the body frame (FRD), metres",
    )
    p.add_argument(
        "--autopilot-timeout-s",
        type=float,
        default=5.0,
        help="MAVLink: wait this long for the autopilot's heartbeat (and PX4's ATTITUDE +"
        " LOCAL_POSITION_NED) before the first frame; silence this long mid-run is a lost link."
        " Either ends the run in the safe state with exit code 4",
    )
    p.add_argument("--setpoint-rate-hz", type=float, default=20.0)
    p.add_argument(
        "--max-speed-mps", type=float, default=1.0, help="last-guard clamp on velocity setpoints"
    )
    p.add_argument(
        "--stall-timeout-s",
        type=float,
        default=2.0,
        help="a live camera silent this long counts as stopped",
    )
    p.add_argument(
        "--safe-hold-s",
        type=float,
        default=2.0,
        help="after the camera stops: keep the safe state (hover) this long, then exit",
    )
    # Off by default: a real vehicle flies no pattern it was not asked for.
    add_search_arguments(p, default="off")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this long")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("-v", "--verbose", action="store_true")


# ------------------------------------------------------------------------ displays


@dataclass
class ShowRecord:
    seq: int
    config_id: int
    t0_s: float


class StaticDisplay:
    """A marker that is already there and never changes: every show 'has been on
    screen' since before the run, so the first frames pair at once."""

    kind = "static"

    def __init__(self, screen: ScreenGeometry, t_start_s: float) -> None:
        self.screen = screen
        self._t_since_s = t_start_s - 10.0
        self._seq = 0
        self._events: list = []

    def show(self, cmd, now_s: float) -> ShowRecord:
        from dynmarker.protocol.events import ShowDisplayed

        self._seq += 1
        t = self._t_since_s
        self._events.append(
            ShowDisplayed(self._seq, cmd.config_id, t, t, t, t, 0.0, 0.0, 0.0, 0.0, 0)
        )
        return ShowRecord(self._seq, cmd.config_id, t)

    def poll_events(self, frame_index: int, now_s: float) -> list:
        out, self._events = self._events, []
        return out

    def close(self) -> None:
        pass


def _EVENT_TYPES() -> dict[str, type]:  # noqa: N802 (a constant, built lazily)
    """The display events a run records: the protocol's and the display policy's."""
    import dataclasses

    from dynmarker.protocol import events

    out = {
        name: obj
        for name, obj in vars(events).items()
        if isinstance(obj, type) and dataclasses.is_dataclass(obj)
    }
    return out


class ReplayDisplay:
    """The recorded display timeline, applied at the frames it was applied live."""

    kind = "replay"

    def __init__(self, run: RecordedRun) -> None:
        from dynmarker.markers.screen import ScreenGeometry

        scr = run.meta.get("screen")
        if not scr:
            raise RunError(f"{run.folder}: meta.json has no screen geometry")
        self.screen = ScreenGeometry(**scr)
        self._shows = [e for e in run.timeline if e.get("kind") == "show"]
        self._events = [e for e in run.timeline if e.get("kind") == "event"]
        self.mismatches: list[str] = []

    def show(self, cmd, now_s: float) -> ShowRecord:
        for i, e in enumerate(self._shows):
            if e["config_id"] == cmd.config_id:
                self._shows.pop(i)
                return ShowRecord(int(e["seq"]), cmd.config_id, float(e["t0_s"]))
        self.mismatches.append(f"show of config {cmd.config_id} was not in the recording")
        return ShowRecord(-1, cmd.config_id, now_s)

    def poll_events(self, frame_index: int, now_s: float) -> list:
        out = []
        while self._events and int(self._events[0]["frame"]) <= frame_index:
            e = self._events.pop(0)
            cls = _EVENT_TYPES().get(e["type"])
            if cls is None:
                raise RunError(f"recorded display event of unknown type {e['type']!r}")
            try:
                out.append(cls(**e["fields"]))
            except TypeError as exc:
                raise RunError(f"recorded {e['type']} event is malformed: {exc}") from None
        return out

    def close(self) -> None:
        pass


def _web_display(args):
    """Start the station server and wait for a display; returns (display, its screen)."""
    import os

    from dynmarker.station.run_web import WebDisplay
    from dynmarker.transports.qr import print_display_url

    # An empty --token (an unset compose variable) means: make a random one.
    token = args.token or os.environ.get("DYNMARKER_TOKEN") or None
    try:
        display = WebDisplay(
            args.host,
            args.port,
            token=token,
            allow_insecure_bind=args.allow_insecure_bind,
            public_address=args.public_address or None,
        )
        display.start()
    except OSError as exc:
        raise RunError(f"cannot listen on {args.host}:{args.port}: {exc}") from None
    try:
        print_display_url(display.display_url, file=sys.stderr, qr=not args.no_qr)
        print(f"headless agent: dynmarker-display --url '{display.agent_url}'", file=sys.stderr)
        try:
            screen = display.wait_for_display(args.display_timeout_s)
        except TimeoutError:
            raise RunError(
                f"no display connected within {args.display_timeout_s:g} s;"
                f" open {display.display_url} on the tablet"
            ) from None
    except BaseException:
        display.close()
        raise
    print(
        f"display connected: {screen.width_px}x{screen.height_px} px, {screen.px_per_mm:.2f} px/mm",
        file=sys.stderr,
    )
    return display, screen


# ------------------------------------------------------------------------ vehicles


def make_vehicle(args, mount: lt.CameraMount):
    if args.vehicle == "none":
        if args.control != "none":
            raise RunError(f"--control {args.control} needs a vehicle (--vehicle sim|mavlink:...)")
        from dynmarker.vehicles.none import NoVehicle

        return NoVehicle()
    if args.vehicle == "sim":
        from dynmarker.vehicles.sim_link import DryRunVehicle

        return DryRunVehicle(
            autopilot=args.autopilot,
            control=args.control,
            mount=mount,
            max_speed_mps=args.max_speed_mps,
        )
    from dynmarker.vehicles.mavlink import MavlinkVehicle

    return MavlinkVehicle(
        args.vehicle[len("mavlink:") :],
        autopilot=args.autopilot,
        control=args.control,
        mount=mount,
        setpoint_rate_hz=args.setpoint_rate_hz,
        max_speed_mps=args.max_speed_mps,
        autopilot_timeout_s=getattr(args, "autopilot_timeout_s", 5.0),
    )


def _wait_for_autopilot(vehicle, args) -> None:
    """A MAVLink link waits for the autopilot before the first frame: no command goes
    into the void. Silence is a loud error, the safe state, and exit code 4."""
    wait = getattr(vehicle, "wait_until_ready", None)
    if wait is None:
        return
    print(
        f"waiting up to {vehicle.autopilot_timeout_s:g} s for the {args.autopilot} autopilot"
        f" on {vehicle.connection} ...",
        file=sys.stderr,
    )
    try:
        waited_s = wait()
    except Exception as exc:  # MavlinkLinkError: what is missing, and where
        print(f"{PROG}: warning: {exc}", file=sys.stderr)
        vehicle.enter_safe_state("autopilot not heard", time.monotonic())
        raise RunError(
            f"vehicle {args.vehicle}: {exc}; no command was sent (heartbeats and hover only)",
            EXIT_VEHICLE,
        ) from None
    print(f"autopilot heard after {waited_s:.2f} s", file=sys.stderr)


#: How long the first marker may take to appear before the operator is told we wait.
FIRST_MARKER_QUIET_S = 2.0


def _wait_for_first_marker(display, config_id: int, args) -> None:
    """A web display: block until the first marker is on screen, before the first frame.

    Until then no frame can be paired (the screen may still be blank), and a
    video file would play on unseen: its frames are what the run is for.
    A display that never shows it (a hidden page, a screen that is off) is an
    error after ``--display-timeout-s``; one that refuses it is an error at once.
    """
    from dynmarker.station.run_web import ShowRefusedError

    wait = getattr(display, "wait_until_shown", None)
    if wait is None:  # static or replayed: on screen already, or applied by frame
        return
    timeout_s = args.display_timeout_s
    try:
        try:
            wait(config_id, min(FIRST_MARKER_QUIET_S, timeout_s))
        except TimeoutError:
            if timeout_s <= FIRST_MARKER_QUIET_S:
                raise
            print(
                f"waiting up to {timeout_s:g} s for the display to show the first marker"
                " (is its screen on and the page in front?)",
                file=sys.stderr,
            )
            wait(config_id, timeout_s - FIRST_MARKER_QUIET_S)
    except TimeoutError:
        raise RunError(
            f"the display connected but did not show the first marker (config {config_id})"
            f" within {timeout_s:g} s; is its screen on and the display page in front?"
        ) from None
    except ShowRefusedError as exc:
        raise RunError(
            f"the display refused the first marker (config {config_id}): {exc}"
        ) from None


def pipeline_T_body_cam(mount: lt.CameraMount) -> np.ndarray:
    """The mount in the pipeline's body FLU frame, (4, 4)."""
    T = np.eye(4)
    T[:3, :3] = R_FLU_FRD @ mount.R_body_cam
    T[:3, 3] = R_FLU_FRD @ mount.t_body_cam_m
    return T


# ---------------------------------------------------------------------------- loop


@dataclass
class RunSummary:
    frames: int = 0
    detections: int = 0
    paired: int = 0
    invalidated: int = 0
    marker_changes: int = 0
    frames_dropped: int = 0
    camera_error: str | None = None
    vehicle_error: str | None = None
    #: Capture time to command sent (LANDING_TARGET or setpoint from a pose), ms:
    #: median, p90 and count; what ArduPilot's PLND_LAG should be set to.
    command_latency_ms: dict | None = None
    safe_state: str | None = None
    vehicle: dict = field(default_factory=dict)
    replay_compared: int = 0
    replay_mismatches: list[str] = field(default_factory=list)
    record_dir: str | None = None
    video_latency_ms: float | None = None
    #: What the search did (``--search-policy``) and the beacon / height report.
    search: dict = field(default_factory=dict)
    beacon: dict = field(default_factory=dict)
    wall_s: float = 0.0


def _frame_record(index: int, frame, now_s: float, res, vehicle) -> dict:
    det = res.detection
    msg = getattr(vehicle, "last_message", None)
    return {
        "index": index,
        "t_capture_s": frame.t_capture_s,
        "t_s": now_s,
        "detected": det is not None,
        "detection_family": None if det is None else det.family,
        "detection_config_id": None if det is None else det.config_id,
        "detection_T_cam_marker": None if det is None else det.T_cam_marker,
        "config_id": res.config_id,
        "T_cam_marker": res.T_cam_marker,
        "invalidated": res.invalidated,
        "v_cam_mps": res.v_cam_mps,
        "omega_cam_radps": res.omega_cam_radps,
        "phase": res.phase,
        "shows": [c.config_id for c in res.shows],
        "vehicle_message": (
            None if msg is None else {"message": type(msg).__name__, **jsonable(msg)}
        ),
        "vehicle_attitude": jsonable(getattr(vehicle, "last_attitude", None)),
        "attitude_status": res.attitude_status,
        "levelled_by": res.levelled_by,
    }


def _compare(rec: dict, live: dict, tol: float = 1e-9) -> list[str]:
    """Differences between a recorded result and its replay (floats to ``tol``)."""
    out = []
    for key in ("detected", "detection_config_id", "config_id", "invalidated", "phase", "shows"):
        if rec.get(key) != live.get(key):
            out.append(f"frame {rec['index']}: {key} {rec.get(key)!r} -> {live.get(key)!r}")
    for key in ("detection_T_cam_marker", "T_cam_marker", "v_cam_mps", "omega_cam_radps"):
        a, b = rec.get(key), live.get(key)
        if (a is None) != (b is None) or (
            a is not None and not np.allclose(np.asarray(a), np.asarray(b), atol=tol, rtol=0)
        ):
            out.append(f"frame {rec['index']}: {key} differs")
    a, b = rec.get("vehicle_message"), live.get("vehicle_message")
    if (a is None) != (b is None) or (a is not None and jsonable(a) != jsonable(b)):
        if not (a and b and _close_dicts(a, b, tol)):
            out.append(f"frame {rec['index']}: vehicle message differs")
    return out


def _close_dicts(a: dict, b: dict, tol: float) -> bool:
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, (int, float)) and isinstance(y, (int, float)):
            if abs(x - y) > tol * max(1.0, abs(x)):
                return False
        elif isinstance(x, list) and isinstance(y, list):
            if not np.allclose(np.asarray(x, float), np.asarray(y, float), atol=tol):
                return False
        elif x != y:
            return False
    return True


def _event_to_record(event, frame_index: int) -> dict:
    from dataclasses import asdict

    return {
        "kind": "event",
        "frame": frame_index,
        "type": type(event).__name__,
        "fields": jsonable(asdict(event)),
    }


def _load_camera_model(args, replay_run: RecordedRun | None) -> CameraModel:
    if args.calibration:
        from dynmarker.cameras.calibration import load_calibration

        # CalibrationError (a ValueError) names the file and the problem: exit 2.
        loaded = load_calibration(Path(args.calibration))
        print(f"calibration {args.calibration}: {loaded.describe()}", file=sys.stderr)
        for text in loaded.warnings:
            print(f"{PROG}: warning: calibration {args.calibration}: {text}", file=sys.stderr)
        return loaded.camera
    if replay_run is not None:
        return replay_run.camera
    raise RunError("--calibration FILE is required (OpenCV or ROS camera_info YAML)")


def _open_camera(args):
    if is_run_folder(args.camera):
        cam = ReplayCamera(args.camera)
        return cam, cam.run
    try:
        source = parse_camera_source(args.camera)
    except ValueError as exc:
        raise RunError(str(exc), EXIT_CAMERA) from None
    fast = args.pace == "fast" and source.kind == "file"
    cam = CameraReader(
        source,
        latency_s=_latency_ms(args) / 1000.0,
        pace=not fast,
        drop_frames=not fast,
        stall_timeout_s=args.stall_timeout_s,
    )
    return cam, None


def _screen_for(args, replay_run: RecordedRun | None) -> ScreenGeometry:
    if replay_run is not None:
        return ReplayDisplay(replay_run).screen
    from dynmarker.markers.screen_presets import screen_preset

    try:
        return screen_preset(args.screen).geometry()
    except ValueError as exc:
        raise RunError(str(exc)) from None


def resolve_dictionary(args, replay_run: RecordedRun | None) -> str | None:
    """The --dictionary as a registered name (a file is read and registered), or None."""
    from dynmarker.markers.dictionaries import canonical_name
    from dynmarker.vision.dictionary_file import load_dictionary_file, looks_like_file

    text = getattr(args, "dictionary", None)
    if text is None and replay_run is not None:
        text = replay_run.meta.get("dictionary")
    if text is None:
        return None
    if looks_like_file(text):
        name = load_dictionary_file(text).name  # DictionaryFileError (ValueError): exit 2
        if replay_run is None and args.display == "web":
            raise RunError(
                f"--dictionary {text}: a custom dictionary needs --display static (the web"
                " display page draws OpenCV's predefined dictionaries only)"
            )
        return name
    try:
        return canonical_name(text)
    except ValueError as exc:
        raise RunError(f"--dictionary: {exc}") from None


def describe_spec(spec) -> str:
    """What a marker is, in words a user can check against a print (sizes in mm)."""
    if spec.kind == "whycon":
        return (
            f"a WhyCon ring, outer diameter {spec.outer_diameter_mm:.1f} mm, inner"
            f" {spec.inner_diameter_mm:.1f} mm (ratio {spec.diameter_ratio:.3f})"
        )
    if spec.kind == "aruco_board":
        ids = list(spec.ids)
        shown = ", ".join(map(str, ids[:12])) + (" ..." if len(ids) > 12 else "")
        gap = f" (gap {spec.separation_mm:.1f} mm)" if len(ids) > 1 else ""
        return (
            f"an ArUco board, {spec.dictionary}, {spec.cols}x{spec.rows} markers of"
            f" {spec.marker_length_mm:.1f} mm{gap}, ids {shown}"
        )
    return spec.kind


def static_print_args(args) -> str:
    """The print-marker options that print the marker this static run looks for."""
    out = f"--screen {args.screen} --marker {args.marker}"
    if args.dictionary:
        out += f" --dictionary {args.dictionary}"
    return out


def record_path(template: str) -> Path:
    """``--record`` with ``{t}`` replaced by the UTC time (a name only; no logic uses it)."""
    import datetime

    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%d-%H%M%S")
    return Path(template.replace("{t}", stamp))


def _resolve_vehicle_args(args, replay_run: RecordedRun | None) -> None:
    """Fill --vehicle/--autopilot/--control defaults: 'none' live, the recording's in a replay."""
    meta = replay_run.meta if replay_run is not None else {}
    if args.vehicle is None:
        recorded = str(meta.get("vehicle", "none"))
        args.vehicle = "sim" if recorded.startswith("mavlink:") else recorded
    if args.autopilot is None:
        args.autopilot = meta.get("autopilot", "ardupilot")
    if args.control is None:
        args.control = meta.get("control", "none") if args.vehicle != "none" else "none"


def _warn_attitude(res, frame_index: int) -> None:
    """A pose levelled without telemetry: say so (at most once a second of frames)."""
    if frame_index % 30 == 0:
        log.warning(
            "frame %d: attitude %s at capture time: levelled by %s%s",
            frame_index,
            res.attitude_status,
            res.levelled_by,
            ", descent held" if res.attitude_hold else "",
        )


def run_station(args) -> RunSummary:
    """The run loop. Raises RunError for problems the user must fix."""
    from dynmarker.station.pipeline import PipelineConfig, StationPipeline

    t_wall0 = time.monotonic()
    summary = RunSummary()
    try:
        landing = landing_options(
            getattr(args, "search_policy", "off"), getattr(args, "search_timeout_s", None)
        )
    except ValueError as exc:
        raise RunError(str(exc)) from None
    cam, replay_run = _open_camera(args)
    _resolve_vehicle_args(args, replay_run)
    camera = _load_camera_model(args, replay_run)
    mount = lt.CameraMount.downward(args.camera_yaw_deg, args.camera_offset_m)
    dictionary = resolve_dictionary(args, replay_run)
    vehicle = make_vehicle(args, mount)  # validates --control before any server starts
    if replay_run is not None:
        display = ReplayDisplay(replay_run)
        screen = display.screen
        strategy = replay_run.meta.get("strategy", "dynamic")
    elif args.display == "static":
        screen = _screen_for(args, None)
        display = StaticDisplay(screen, time.monotonic())
        strategy = "static_aruco" if args.marker == "aruco" else "static_whycon"
    else:
        display, screen = _web_display(args)
        strategy = "dynamic"
    recorder = None
    try:  # the web display is already listening: close it on any error
        # A MAVLink autopilot streams its attitude: level every pose with it. Without
        # one (no vehicle, the dry run, a replay) the camera is taken as level.
        feeds_attitude = hasattr(vehicle, "feed_attitude") and replay_run is None
        config = PipelineConfig(
            strategy=strategy,
            attitude="telemetry" if feeds_attitude else "none",
            landing=landing,
        )
        if dictionary is not None:
            config = replace(config, marker=replace(config.marker, aruco_dictionary=dictionary))
        pipeline = StationPipeline(camera, screen, pipeline_T_body_cam(mount), config)
        if args.record:
            record_dir = record_path(args.record)
            recorder = RunRecorder(
                record_dir,
                camera=camera,
                meta={
                    "screen": {
                        "width_px": screen.width_px,
                        "height_px": screen.height_px,
                        "px_per_mm": screen.px_per_mm,
                    },
                    "strategy": strategy,
                    "display": display.kind,
                    "camera_source": str(args.camera),
                    "video_latency_ms": args.video_latency_ms,
                    "vehicle": args.vehicle,
                    "autopilot": args.autopilot,
                    "control": args.control,
                    "camera_yaw_deg": args.camera_yaw_deg,
                    "camera_offset_m": list(args.camera_offset_m),
                    "dictionary": args.dictionary,
                },
            )
            summary.record_dir = str(record_dir)
        pipeline.load_detectors()  # not on the first frame, while the camera's frames drop
    except BaseException:
        display.close()
        raise
    recorded_results = {r["index"]: r for r in replay_run.results} if replay_run else {}
    latency = None
    summary.video_latency_ms = None if replay_run else _latency_ms(args)
    if args.video_latency_ms == "auto" and replay_run is None:
        from dynmarker.cameras.latency import VideoLatencyEstimator

        latency = VideoLatencyEstimator()

    def send_shows(cmds, frame_index: int, now_s: float) -> None:
        for cmd in cmds:
            if display.kind == "static" and summary.marker_changes == 0:
                # A printed marker must match this exactly: say what we look for.
                print(
                    f"static display: looking for {describe_spec(cmd.model_spec)}"
                    f" (print it: dynmarker-station print-marker {static_print_args(args)})",
                    file=sys.stderr,
                )
            rec = display.show(cmd, now_s)
            pipeline.on_show_sent(cmd, rec.seq, rec.t0_s)
            summary.marker_changes += 1
            if recorder:
                recorder.display_event(
                    {
                        "kind": "show",
                        "frame": frame_index,
                        "seq": rec.seq,
                        "config_id": cmd.config_id,
                        "t0_s": rec.t0_s,
                        "spec": cmd.displayed_spec,
                        "model_spec": cmd.model_spec,
                        "reason": cmd.reason,
                    }
                )

    try:
        try:
            cam.open()  # a camera that cannot open is an error before anything is sent
            if cam.source.live:
                # Drained from now on (newest frame wins): the first frame read is fresh,
                # not one a device or stream buffered while we waited for the display.
                cam.start()
        except CameraOpenError as exc:
            raise RunError(str(exc), EXIT_CAMERA) from None
        try:
            vehicle.start(time.monotonic())
        except Exception as exc:
            raise RunError(f"vehicle {args.vehicle}: {exc}", EXIT_VEHICLE) from None
        _wait_for_autopilot(vehicle, args)
        t_start_s = time.monotonic()
        if replay_run is not None:
            starts = [e for e in replay_run.timeline if e.get("kind") == "start"]
            if starts:
                t_start_s = float(starts[0]["t_s"])
        if recorder:
            recorder.display_event({"kind": "start", "t_s": t_start_s})
        first_shows = pipeline.start(t_start_s)
        send_shows(first_shows, -1, t_start_s)
        if first_shows:
            _wait_for_first_marker(display, first_shows[-1].config_id, args)
        cam.start()  # a video file plays from here: its first frames can show the marker
        index = 0
        command_latency_s: list[float] = []
        while True:
            if args.max_frames is not None and summary.frames >= args.max_frames:
                break
            if args.duration_s is not None and time.monotonic() - t_wall0 >= args.duration_s:
                break
            try:
                frame = cam.read(timeout_s=1.0)
            except CameraStoppedError as exc:
                summary.camera_error = str(exc)
                break
            if frame is None:
                if cam.source.live and replay_run is None:
                    continue  # read timeout: the stall detector decides when it is dead
                break  # the file or the recording ended
            if (frame.image.shape[1], frame.image.shape[0]) != (camera.width_px, camera.height_px):
                raise RunError(
                    f"the calibration is for {camera.width_px}x{camera.height_px} images but"
                    f" the camera gives {frame.image.shape[1]}x{frame.image.shape[0]}",
                    EXIT_CAMERA,
                )
            rec = recorded_results.get(frame.index) if replay_run else None
            now_s = float(rec["t_s"]) if rec is not None else time.monotonic()
            if rec is not None and rec.get("vehicle_attitude") and hasattr(vehicle, "attitude"):
                # A replayed PX4 conversion uses the attitude the live run used.
                a = rec["vehicle_attitude"]
                vehicle.attitude = lt.VehicleAttitude(
                    a["roll_rad"], a["pitch_rad"], a["yaw_rad"], np.array(a["position_ned_m"])
                )
            for event in display.poll_events(frame.index, now_s):
                pipeline.on_display_event(event)
                if latency is not None and hasattr(event, "tb_s"):
                    latency.on_displayed(event.config_id, event.tb_s)
                if recorder:
                    recorder.display_event(_event_to_record(event, frame.index))
            if feeds_attitude:
                vehicle.feed_attitude(pipeline.attitude, now_s, pipeline.height)
            res = pipeline.process_frame(frame.image, frame.t_capture_s, now_s)
            if feeds_attitude and res.T_cam_marker is not None and res.levelled_by != "telemetry":
                _warn_attitude(res, frame.index)
            det = res.detection
            if latency is not None and det is not None:
                if latency.on_named_detection(det.config_id, frame.t_arrival_s) is not None:
                    est = latency.estimate_s()
                    if est is not None:
                        cam.set_latency_s(est)
                        summary.video_latency_ms = est * 1000.0
            obs = TargetObservation(
                t_capture_s=frame.t_capture_s,
                T_cam_marker=res.T_cam_marker,
                yaw_observable=bool(det is not None and det.yaw_observable),
                family=res.family,
            )
            command = None
            if res.T_cam_marker is not None:
                command = VelocityCommand(res.v_cam_mps, res.omega_cam_radps)
            vehicle.on_frame(obs, command, now_s)
            if res.T_cam_marker is not None and getattr(vehicle, "last_message", None):
                command_latency_s.append(time.monotonic() - frame.t_capture_s)
            problem = vehicle.link_problem(now_s) if hasattr(vehicle, "link_problem") else None
            if problem is not None:
                summary.vehicle_error = problem
                break
            send_shows(res.shows, frame.index, now_s)
            if hasattr(display, "publish"):
                display.publish(frame, res, getattr(cam, "latency_s", None))
            summary.frames += 1
            summary.detections += int(det is not None)
            summary.paired += int(res.T_cam_marker is not None)
            summary.invalidated += int(res.invalidated)
            record = _frame_record(frame.index, frame, now_s, res, vehicle)
            if recorder:
                recorder.frame(frame.index, frame.image, frame.t_capture_s, frame.t_arrival_s)
                recorder.result(record)
            if rec is not None:
                summary.replay_compared += 1
                summary.replay_mismatches.extend(_compare(jsonable(rec), jsonable(record)))
            index += 1
            if args.verbose and res.shows:
                log.info("frame %d: marker -> %s", frame.index, [c.config_id for c in res.shows])
        if summary.camera_error is not None or summary.vehicle_error is not None:
            # Commands stop now; the link holds its safe state, then we exit.
            reason = "camera stopped" if summary.camera_error else summary.vehicle_error
            vehicle.enter_safe_state(reason, time.monotonic())
            time.sleep(max(0.0, args.safe_hold_s))
        elif replay_run is None:
            # Any end of a live run leaves the vehicle hovering, not on its last command;
            # a real link keeps streaming hover for a while so the autopilot sees it.
            vehicle.enter_safe_state("run ended", time.monotonic(), critical=False)
            if getattr(vehicle, "is_real_link", False) and args.control == "velocity":
                time.sleep(max(0.0, min(args.safe_hold_s, 2.0)))
    except BaseException as exc:
        # Whatever broke (a bug, Ctrl-C), the vehicle hears it and holds before we go.
        if getattr(vehicle, "stats", None) is not None and vehicle.stats.safe_state_reason is None:
            reason = "interrupted" if isinstance(exc, KeyboardInterrupt) else "station error"
            vehicle.enter_safe_state(reason, time.monotonic())
            if not isinstance(exc, RunError):
                time.sleep(max(0.0, min(args.safe_hold_s, 2.0)))
        raise
    finally:
        if "command_latency_s" in locals() and command_latency_s:
            lat_ms = 1000.0 * np.asarray(command_latency_s)
            summary.command_latency_ms = {
                "median": float(np.median(lat_ms)),
                "p90": float(np.percentile(lat_ms, 90)),
                "n": int(lat_ms.size),
            }
        summary.frames_dropped = int(getattr(cam, "frames_dropped", 0))
        stats = vehicle.stats
        summary.safe_state = stats.safe_state_reason
        summary.vehicle = {
            "name": vehicle.name,
            "frames": stats.frames,
            "landing_targets_sent": stats.landing_targets_sent,
            "setpoints_sent": stats.setpoints_sent,
            "hover_setpoints_sent": stats.hover_setpoints_sent,
            "heartbeats_sent": stats.heartbeats_sent,
            "autopilot_heartbeats_heard": getattr(vehicle, "autopilot_heartbeats_heard", None),
            "events": list(stats.events),
        }
        vehicle.close()
        cam.close()
        display.close()
        if recorder:
            recorder.close()
        if isinstance(display, ReplayDisplay):
            summary.replay_mismatches.extend(display.mismatches)
        summary.search = pipeline.pilot.search_summary()
        summary.beacon = pipeline.beacon_summary()
        summary.wall_s = time.monotonic() - t_wall0
    return summary


def plnd_lag_s(command_latency_ms: dict) -> float:
    """ArduPilot's PLND_LAG for this latency: the p90, in its 0.02 s minimum and 0.01 s steps."""
    return max(0.02, round(command_latency_ms["p90"] / 1000.0, 2))


def _print_latency(summary: RunSummary, args) -> None:
    lat = summary.command_latency_ms
    if lat is None:
        return
    video = summary.video_latency_ms
    where = "measured" if args.video_latency_ms == "auto" else "configured"
    print(
        f"latency capture -> command: median {lat['median']:.0f} ms, p90 {lat['p90']:.0f} ms"
        f" over {lat['n']} commands (video latency {where}:"
        f" {0.0 if video is None else video:.0f} ms)",
        file=sys.stderr,
    )
    if args.autopilot == "ardupilot" and args.control == "landing-target":
        note = ""
        if where == "configured" and not video:
            note = " plus your camera's latency (--video-latency-ms is 0)"
        print(
            f"ArduPilot ignores LANDING_TARGET time_usec: set PLND_LAG to about"
            f" {plnd_lag_s(lat):.2f} s{note} (README: 'ArduPilot and PLND_LAG')",
            file=sys.stderr,
        )


def run(args) -> int:
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        summary = run_station(args)
    except RunError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return exc.code
    except CameraError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_CAMERA
    except ValueError as exc:  # CalibrationError, bad recordings, bad specs
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = jsonable(summary.__dict__)
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"frames {summary.frames}, detections {summary.detections}, paired {summary.paired},"
            f" invalidated {summary.invalidated}, marker changes {summary.marker_changes},"
            f" dropped {summary.frames_dropped}"
        )
        if summary.replay_compared:
            print(
                f"replay: {summary.replay_compared} frames compared,"
                f" {len(summary.replay_mismatches)} mismatches"
            )
            for m in summary.replay_mismatches[:20]:
                print(f"  {m}")
    _print_latency(summary, args)
    if summary.camera_error:
        print(f"{PROG}: error: {summary.camera_error}; vehicle link in safe state", file=sys.stderr)
        return EXIT_CAMERA
    if summary.vehicle_error:
        print(
            f"{PROG}: error: vehicle {args.vehicle}: {summary.vehicle_error};"
            " vehicle link in safe state",
            file=sys.stderr,
        )
        return EXIT_VEHICLE
    if summary.replay_mismatches:
        return EXIT_REPLAY_MISMATCH
    return 0
