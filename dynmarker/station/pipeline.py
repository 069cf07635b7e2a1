"""The station's per-frame step: perception → a(t) timeline → marker controller → PBVS.

Shared by the simulator and the real ``run`` command, so nothing here knows
about the simulator: the host gives it camera frames with their capture
time (station time) and the display's protocol events, sends the shows it
asks for, and flies the velocity it returns.

One frame, ``process_frame(image, t_capture_s, now_s)``:

1. the timeline says which configs can be on screen at ``t_capture_s``
   (exactly one: use its model; several: only a detection that names its
   own config — id banks — may be paired; the frame is otherwise
   *invalidated*, never paired with a guess);
2. the detectors for those configs' families run on the image;
3. the pose (marker in camera frame) is levelled with the vehicle's attitude
   at the capture time (autopilot telemetry, ``dynmarker.control.attitude``),
   then goes to the predictor, the marker controller (distance → family and
   size; a new config is returned in ``StepResult.shows`` for the host to
   send) and the landing logic + PBVS, which give the camera velocity and the
   same in the body frame.

Attitude (``PipelineConfig.attitude``): with ``"telemetry"`` (the default)
the host feeds ``pipeline.attitude`` (an ``AttitudeTracker``) the autopilot's
ATTITUDE samples with their arrival times and its TIMESYNC answers; each
frame is levelled with the attitude interpolated at its capture time. When
that attitude is missing or stale (``StepResult.attitude_status``) the
station falls back and holds the descent until telemetry is back, so a stale
attitude never lowers the vehicle on a tilted estimate: meanwhile a 6-DoF
ArUco pose levels with its own normal (the screen lies level) and a WhyCon
pose (its normal is two-fold ambiguous) is taken as level, to keep centring. ``"none"``: the
camera is taken as level (a gimbal, or no autopilot telemetry at all).

The host loop::

    for cmd in pipeline.start(now):            # the first config (WhyCon)
        seq = session.show(cmd.config_id, cmd.displayed_spec, now)
        pipeline.on_show_sent(cmd, seq, now)
    ...
    res = pipeline.process_frame(image, t_capture_s, now)
    (send res.shows the same way; fly res.v_body_mps, res.yaw_rate_radps)
    ...
    pipeline.on_display_event(event)           # every StationSession event

Frames: camera (OpenCV), marker (= screen: x right, y down, z into the
screen), body (FLU: x forward, y left, z up), ``T_body_cam`` the mount.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from dynmarker.control.altitude import HeightTracker, height_from_range
from dynmarker.control.attitude import (
    AttitudeConfig,
    AttitudeLookup,
    AttitudeTracker,
    R_level_body_from_marker,
    level_T_cam_marker,
)
from dynmarker.control.delays import timeline_margin_s
from dynmarker.control.descent import DescentSchedule, FixRate
from dynmarker.control.landing import LandingConfig, LandingController, LandingState, PoseInput
from dynmarker.control.marker_controller import (
    MarkerCommand,
    MarkerController,
    MarkerControllerConfig,
)
from dynmarker.control.pbvs import MountTwist, PbvsGains
from dynmarker.control.predictor import RelativePosePredictor
from dynmarker.control.search import SearchConfig, SearchController, SearchPhase
from dynmarker.control.timeline import MarkerTimeline
from dynmarker.geometry.camera import CameraModel
from dynmarker.geometry.transforms import make_T, rot_z
from dynmarker.geometry.vec3 import matT_vec, split_T
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard, Beacon, WhyCon
from dynmarker.protocol.events import (
    ChangeUnconfirmed,
    DisplayDisconnected,
    ShowDisplayed,
    ShowReceived,
)
from dynmarker.station.beacon_observer import BeaconObservation, BeaconObserver
from dynmarker.vision.results import Detection

Strategy = Literal["dynamic", "static_aruco", "static_whycon"]
#: "none": every frame is paired with the newest commanded config (a naive station).
TimingMode = Literal["paper-safe", "paper-optimised", "timeline", "none"]
AttitudeMode = Literal["telemetry", "none"]


@dataclass(frozen=True)
class LandingOptions:
    """How the station lands: the landing logic's settings plus the operator's signal.

    Heights are of the camera above the screen, m (``control.landing``).
    """

    hover_height_m: float = 2.5
    descent_speed_mps: float = 0.25
    touchdown_height_m: float = 0.20
    centre_tolerance_m: float = 0.04
    centre_tolerance_frac: float = 0.05
    #: The landing signal is given once tracking was centred this long (the
    #: paper's operator sent it when tracking at 2.5 m was stable); None: never.
    land_after_centred_s: float | None = 1.0
    lambda_v: float = 1.2
    lambda_w: float = 1.0
    v_max_mps: float = 0.8
    w_max_radps: float = 0.7
    stale_after_s: float = 0.4
    #: Predict the pose forward over the video delay (the paper's observer/predictor).
    predictor: bool = True
    #: Descend on intermittent fixes through the predictor at a speed scheduled by the
    #: height, the fix rate and the estimate's uncertainty (``control.descent``); None:
    #: the constant ``descent_speed_mps`` on fresh measured poses only.
    schedule: DescentSchedule | None = field(default_factory=DescentSchedule)
    #: No fix for this long: the target is lost (hold, then climb), s (PX4's PLD_BTOUT).
    lost_timeout_s: float = 1.5
    #: Nothing acquired for ``search_after_s``: climb and fly a search pattern
    #: (``control.search``; its policy says what a timeout does). None (the default,
    #: so no host flies a pattern it was not asked for): no search, the vehicle
    #: holds where it is. ``dynmarker-station sim`` and the landing bench turn it on
    #: with ``--search-policy``.
    search: SearchConfig | None = None
    search_after_s: float = 8.0
    #: Beacon fixes (a bearing and the reported height) carry the vehicle down to
    #: this height and no lower, m: below it WhyCon must have taken over (None: 0.75 x
    #: the marker controller's beacon exit distance). A beacon position rests on the
    #: height report; it never brings the vehicle to the ground.
    beacon_floor_m: float | None = None
    #: A beacon fix's position is refused when the distance the reported height gives
    #: exceeds this factor times the distance the beacon's apparent size gives (a height
    #: report too high, which would bring the vehicle down faster and lower than it
    #: thinks: the station holds rather than descend on it).
    beacon_height_check_factor: float = 1.6
    #: Flying on beacon fixes alone the horizontal command changes by at most this
    #: much per second, m/s^2: an accelerating multirotor tilts (3 m/s^2: 17 deg), and
    #: a tilting camera's bearing is off by whatever error the tilt's timing has (at
    #: 20 m a degree is 35 cm; seen: fixes running 3 m off in 0.3 s after a step).
    beacon_accel_mps2: float = 0.6
    #: A beacon fix farther than this many standard deviations (its own and the
    #: prediction's) from the prediction is not fused; after ``beacon_gate_max``
    #: refused in a row the estimate starts again from the next one (it, not the
    #: fixes, was wrong).
    beacon_gate_sigma: float = 4.0
    beacon_gate_max: int = 8


@dataclass(frozen=True)
class PipelineConfig:
    strategy: Strategy = "dynamic"
    timing: TimingMode = "timeline"
    #: Off: configs of one family reuse their ids / WhyCon ratio (the marker controller
    #: allocates no banks) and the timeline alone pairs frames.
    id_banks: bool = True
    landing: LandingOptions = field(default_factory=LandingOptions)
    marker: MarkerControllerConfig = field(default_factory=MarkerControllerConfig)
    #: Largest marker the display may show (the paper's 15 cm), mm; None: the screen decides.
    max_marker_mm: float | None = None
    #: The camera's frame period, s (the paper's d_frame, for paper-optimised).
    frame_period_s: float = 1 / 30
    #: How wrong a frame's capture time may be (video latency jitter), s: with the
    #: clock-sync error and the panel response it makes the timeline's margin.
    capture_time_error_s: float = 0.030
    clock_sync_error_s: float = 0.002
    panel_response_s: float = 0.005
    #: The camera's declared sensing window (rolling-shutter readout + longest
    #: exposure), s: a frame stamped t integrated the screen over [t - window, t],
    #: so the margin around each tb grows by the whole window (0: global shutter,
    #: instantaneous exposure).
    sensing_window_s: float = 0.0
    #: Level each pose with the autopilot's attitude ("telemetry") or take the camera
    #: as level ("none": a gimbal, or the --no-attitude comparison).
    attitude: AttitudeMode = "telemetry"
    attitude_tracking: AttitudeConfig = field(default_factory=AttitudeConfig)
    #: Hold descent while a commanded change is overdue (not confirmed displayed in
    #: the display policy's bound) unless a detection names it (issue 15).
    hold_unconfirmed: bool = True
    #: When a config is first named, the undetected frames just before are searched
    #: again (at most this many) with the detector state that found it: the frames
    #: of the change a cold search missed. The latency is timed from the earliest.
    resight_frames: int = 8

    def __post_init__(self) -> None:
        if self.attitude not in ("telemetry", "none"):
            raise ValueError(f"attitude must be 'telemetry' or 'none', got {self.attitude!r}")
        if not (math.isfinite(self.sensing_window_s) and self.sensing_window_s >= 0):
            raise ValueError(f"sensing_window_s must be >= 0, got {self.sensing_window_s}")


@dataclass
class StepResult:
    """What one frame gave. Poses in the camera frame; commands in camera and body frames."""

    t_capture_s: float
    t_s: float
    detection: Detection | None = None
    config_id: int | None = None  # config whose model the pose was computed with
    T_cam_marker: np.ndarray | None = None  # the pose flown on (paired), (4, 4)
    family: str | None = None
    invalidated: bool = False  # frame could show more than one config: not paired
    candidates: tuple[int, ...] = ()
    v_cam_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    omega_cam_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_body_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw_rate_radps: float = 0.0
    phase: str = "acquire"
    descending: bool = False
    shows: list[MarkerCommand] = field(default_factory=list)
    distance_m: float | None = None
    height_est_m: float | None = None
    lookup_reason: str = ""
    by_bank: bool = False
    land: bool = False  # the landing logic hands over to the vehicle's landing mode
    control_reason: str = ""
    #: The beacon fix of this frame (bearing; position when attitude and height are known).
    beacon: BeaconObservation | None = None
    #: The beacon fix was flown on (it gave this frame's pose).
    beacon_flown: bool = False
    #: The autopilot's height report at the capture time: the camera's height above the
    #: ground, m (None unless ``height_status`` is ok), and its status (ok / stale /
    #: missing / out_of_range / no_attitude / inconsistent).
    height_report_m: float | None = None
    height_status: str = "missing"
    #: The attitude at the capture time: ok / held / stale / missing, or off (mode none).
    attitude_status: str = "off"
    #: How the pose was levelled: telemetry, marker (its own normal), assumed (level camera).
    levelled_by: str | None = None
    tilt_est_deg: float | None = None
    #: The levelled pose the controller used (before the virtual-camera shift), (4, 4).
    T_levelled_cam_marker: np.ndarray | None = None
    #: The descent was held because the attitude was missing or stale.
    attitude_hold: bool = False
    #: The estimate flown on: fixes per second lately, horizontal std (m), and how old
    #: its newest fix was (s, station belief); None without one.
    fix_rate_hz: float | None = None
    sigma_xy_m: float | None = None
    fix_age_s: float | None = None
    #: The first detection naming its config: the capture time (as stamped) of the
    #: earliest frame of the run of undetected frames just before it that shows the
    #: same config when searched again (``ConfigPairing.resight``); this frame's when
    #: none does. None when the detection names nothing or its config was named before.
    first_sighting_t_capture_s: float | None = None


class StationPipeline:
    """Perception, a(t), marker control, landing and PBVS for one camera and one display."""

    def __init__(
        self,
        camera: CameraModel,
        screen: ScreenGeometry,
        T_body_cam: np.ndarray,
        config: PipelineConfig | None = None,
    ) -> None:
        self.camera = camera
        self.screen = screen
        self.T_body_cam = np.asarray(T_body_cam, dtype=np.float64)
        self.config = config or PipelineConfig()
        # One job each: what to show, which config a frame shows, whether the display
        # link allows descent, and how to fly.
        self.planner = MarkerPlanner(camera, screen, self.config)
        self.controller = self.planner.controller
        self.pairing = ConfigPairing(camera, self.config, self.controller.banks, screen.size_mm)
        self.timeline = self.pairing.timeline
        self.link_state = DisplayLinkState(self.config.hold_unconfirmed)
        self.pilot = LandingPilot(
            self.T_body_cam, self.config, camera.half_fov_min_rad, fx_px=camera.fx
        )
        self.landing = self.pilot.landing
        self._pending_shows: list[MarkerCommand] = []
        self._current: MarkerCommand | None = None
        self._started = False
        self.n_frames = 0
        self.n_invalidated = 0
        # The frames since the last detection (image, stamped capture time), newest last.
        self._undetected: deque[tuple[np.ndarray, float]] = deque(
            maxlen=max(1, self.config.resight_frames)
        )
        self._named: set[int] = set()
        #: The autopilot's attitude stream (the host feeds it; see the module docstring).
        self.attitude = self.pilot.attitude
        # The beacon (opt-in, marker.beacon_acquire): bearing fixes while it is shown.
        self.beacon = BeaconObserver(camera)
        #: The autopilot's height report (DISTANCE_SENSOR), on the attitude's clock: the
        #: host feeds it (``dynmarker.station.sim_telemetry``, ``vehicles.mavlink``).
        self.height = HeightTracker(self.attitude.clock)
        #: Beacon fixes without a usable height (no position: nothing flown on them),
        #: and those refused because the height disagreed with the beacon's size.
        self.n_beacon_fixes_unplaced = 0
        self.n_beacon_height_inconsistent = 0
        lo = self.config.landing
        self.pilot.beacon_floor_m = (
            lo.beacon_floor_m
            if lo.beacon_floor_m is not None
            else 0.75 * self.controller.beacon_exit_m
        )

    def beacon_summary(self) -> dict:
        """What the beacon and the height report did, for a run's summary."""
        h = self.height
        return {
            "fixes": self.beacon.n_fixes,
            "fixes_flown": self.pilot.n_beacon_fixes_flown,
            "fixes_unplaced": self.n_beacon_fixes_unplaced,
            "height_inconsistent": self.n_beacon_height_inconsistent,
            "floor_hold_steps": self.pilot.n_beacon_floor_holds,
            "fixes_gated": self.pilot.n_beacon_fixes_gated,
            # The capture-time correction the beacon's code fit settled on: the error of
            # the station's latency belief while nothing else could confirm it.
            "time_offset_ms": round(1000.0 * self.beacon.detector.time_offset_s, 1),
            "height_reports": h.n_samples,
            "height_reports_invalid": h.n_invalid,
        }

    @property
    def n_attitude_fallbacks(self) -> int:
        """Paired frames levelled without telemetry although it was asked for."""
        return self.pilot.n_attitude_fallbacks

    # --- host API -----------------------------------------------------------

    def start(self, now_s: float) -> list[MarkerCommand]:
        """The first config(s) to show; call once the display session is open."""
        if not self._started:
            self._started = True
            cmd = self.planner.initial_command(now_s, self.reported_height_m(now_s)[0])
            if cmd is not None:
                self._pending_shows.append(cmd)
        return self._take_shows()

    def load_detectors(self) -> None:
        """Build the detectors now rather than on the first frame that needs one.

        Their first use imports OpenCV's ArUco and SciPy's optimiser code, about a
        second of CPU (several under load): spent on the first frame, it stalls a
        real-time host's loop while the camera's frames are dropped, and the first
        pose is that stale. A host calls this before its camera starts. Nothing the
        pipeline decides changes: the detectors are the ones the first frame builds.
        """
        self.pairing.load_detectors()

    def on_show_sent(self, cmd: MarkerCommand, seq: int, t0_s: float) -> None:
        """The host sent ``cmd`` as show ``seq`` at ``t0_s``: a(t) learns of it now."""
        self.pairing.commanded(cmd, t0_s)

    def on_display_event(self, event) -> None:
        """Feed every event the display hub reports (others are ignored)."""
        self.link_state.on_event(event)
        self.pairing.display_event(event)

    def on_display_link_down(self, now_s: float) -> None:
        """The display's connection is gone: hold the height until it is back.

        The last confirmed marker is still on screen, so poses stay valid and the
        vehicle keeps centring; but no change can be confirmed, so it must not
        come closer (the next size or family could never be shown). The hold
        ends when the display confirms a config again (the one re-sent on
        reconnect), i.e. at the next ShowDisplayed.
        """
        self.link_state.display_down_since_s = now_s

    def set_timing_errors(self, capture_time_error_s: float, clock_sync_error_s: float) -> None:
        """The host's measured capture-time and clock-sync errors, s: they replace the
        configured ones in the timeline's margin from the next frame on."""
        margin = (
            timeline_margin_s(
                capture_time_error_s, clock_sync_error_s, self.config.panel_response_s
            )
            # The exposure and readout are the camera's, not the link's: they stay.
            + self.config.sensing_window_s
        )
        self.pairing.set_margin_s(margin)

    @property
    def margin_s(self) -> float:
        """The timeline's margin around each presented time, s."""
        return self.pairing.margin_s

    @property
    def display_link_down(self) -> bool:
        return self.link_state.display_down_since_s is not None

    @property
    def change_unconfirmed(self) -> int | None:
        """The overdue config id descent is held for, or None."""
        u = self.link_state.unconfirmed
        return None if u is None else u[0]

    @property
    def started(self) -> bool:
        """Has ``start`` given the first config yet?"""
        return self._started

    @property
    def current(self) -> MarkerCommand | None:
        """The last config asked for (what should be on screen)."""
        return self._current

    def process_frame(self, image: np.ndarray, t_capture_s: float, now_s: float) -> StepResult:
        self.n_frames += 1
        res = StepResult(t_capture_s=t_capture_s, t_s=now_s)
        res.height_report_m, res.height_status = self.reported_height_m(t_capture_s)
        res.beacon = self._observe_beacon(image, t_capture_s, res.height_report_m)
        det, lookup, cands = self.pairing.perceive(image, t_capture_s, now_s)
        res.detection = det
        if det is None:
            self._undetected.append((image, t_capture_s))
        else:
            if det.config_id is not None and det.config_id not in self._named:
                self._named.add(det.config_id)
                earlier = []
                if self.config.resight_frames > 0:
                    earlier = self.pairing.resight(list(reversed(self._undetected)), det)
                res.first_sighting_t_capture_s = earlier[-1] if earlier else t_capture_s
            self._undetected.clear()
        res.candidates = tuple(cands)
        res.lookup_reason = lookup.reason if lookup is not None else "no detection"
        if lookup is not None and lookup.ambiguous:
            res.invalidated = True
            self.n_invalidated += 1
        paired = det is not None and lookup is not None and not lookup.ambiguous
        if paired:
            res.config_id = lookup.config_id
            res.T_cam_marker = det.T_cam_marker
            res.family = lookup.model_spec.kind
            res.distance_m = det.distance_m
            res.by_bank = lookup.by_bank
            if lookup.by_bank:
                self.link_state.on_named_detection(lookup.config_id)
        # Marker controller: distance of the paired pose only (an unpaired pose lies),
        # or of the beacon fix (its code names its config: it is never unpaired).
        d_ctl = res.distance_m
        if d_ctl is None and res.beacon is not None:
            d_ctl = res.beacon.distance_m
        h_now = self.reported_height_m(now_s)[0]
        cmd = self.planner.update_controller(d_ctl, now_s, h_now)
        if cmd is not None:
            self._pending_shows.append(cmd)
        # Landing + PBVS.
        allowed = self.link_state.descent_allowed
        self.pilot.control(
            res, det if paired else None, now_s, descent_allowed=allowed, height_now_m=h_now
        )
        res.shows = self._take_shows()
        return res

    def reported_height_m(self, t_s: float) -> tuple[float | None, str]:
        """The camera's height above the ground at station time ``t_s`` from the
        autopilot's height report, m, and its status; None unless it is "ok".

        The rangefinder's slant range is levelled with the attitude at that time, and
        the mount's lever arm added (the camera sits ``T_body_cam`` from the sensor at
        the body origin). Without a usable attitude there is no height ("no_attitude"):
        a slant range is not a height.
        """
        look = self.height.lookup(t_s)
        if not look.usable:
            return None, look.status
        if self.config.attitude == "none":
            return look.range_m + float(self.T_body_cam[2, 3]), "ok"
        att = self.attitude.lookup(t_s)
        if not att.usable:
            return None, "no_attitude"
        h_body = height_from_range(look.range_m, att.roll_rad, att.pitch_rad)
        dz = float((att.R_level_body_flu @ self.T_body_cam[:3, 3])[2])
        h = h_body + dz
        return (h, "ok") if h > 0 else (None, "out_of_range")

    def _observe_beacon(self, image, t_capture_s: float, height_m: float | None):
        """The beacon observation of this frame (None unless a beacon is on screen)."""
        cur = self._current
        if cur is None or not isinstance(cur.model_spec, Beacon):
            return self.beacon.observe(image, t_capture_s, None, None, None)
        R_lcam_cam = None
        att = self.attitude.lookup(t_capture_s)
        if self.config.attitude == "none":
            R_lcam_cam = np.eye(3)
        elif att.usable:
            R_bc = self.T_body_cam[:3, :3]
            R_lcam_cam = R_bc.T @ att.R_level_body_flu @ R_bc
        tb = self.pairing.presented_s(cur.config_id)
        obs = self.beacon.observe(
            image, t_capture_s, cur.config_id, cur.model_spec, tb, R_lcam_cam, height_m
        )
        if obs is None:
            return None
        if obs.p_lcam_marker_m is None:
            self.n_beacon_fixes_unplaced += 1
            return obs
        if not self._height_agrees(obs, cur.model_spec):
            self.n_beacon_height_inconsistent += 1
            return replace(obs, p_lcam_marker_m=None, distance_m=None)
        return obs

    def _height_agrees(self, obs: BeaconObservation, spec: Beacon) -> bool:
        """Is the distance the height report gives no farther than the beacon's apparent
        size allows?

        The patch's pixel area is a range independent of the rangefinder, but a
        one-sided one: the detector's mask can cover part of the patch (seen: a fifth
        of it for a second), never much more than all of it (blur adds a pixel or two
        around it). So the size's distance is about an upper bound, and a height
        report too high (the dangerous direction: the vehicle would come down faster
        and lower than it believes) is caught beyond ``beacon_height_check_factor``
        times it. One too low only makes the beacon's descent stop higher up."""
        area_px = obs.fix.area_px
        if not area_px > 0:
            return False
        a_m2 = spec.width_mm * spec.height_mm * 1e-6
        d_size_m = math.sqrt(self.camera.fx * self.camera.fy * a_m2 / area_px)
        return obs.distance_m <= self.config.landing.beacon_height_check_factor * d_size_m

    def tick(self, now_s: float) -> StepResult:
        """No frame arrived (video stalled): run the landing logic without a pose
        (it holds, then climbs to re-acquire), so a host can keep commanding."""
        res = StepResult(t_capture_s=now_s, t_s=now_s)
        self.pilot.control(res, None, now_s, descent_allowed=self.link_state.descent_allowed)
        return res

    def _take_shows(self) -> list[MarkerCommand]:
        out, self._pending_shows = self._pending_shows, []
        if out:
            self._current = out[-1]
        return out


# --------------------------------------------------------------------------
# Geometry helpers and the glue to dynmarker.control and dynmarker.vision.


def desired_T_cam_marker(T_body_cam: np.ndarray, height_m: float) -> np.ndarray:
    """Where the marker should be seen: body origin above the screen centre at
    ``height_m``, image axes along the marker's (yaw aligned). (4, 4)."""
    p_cam_body = -T_body_cam[:3, :3].T @ T_body_cam[:3, 3]
    return make_T(np.eye(3), p_cam_body + np.array([0.0, 0.0, height_m]))


def levelled_T_cam_marker(
    det: Detection,
    R_level_body: np.ndarray | None = None,
    T_body_cam: np.ndarray | None = None,
) -> np.ndarray:
    """The pose seen from the levelled camera: keep the translation and only the
    yaw of the rotation (none for WhyCon). (4, 4)

    ``R_level_body`` (3, 3, FLU) is the body's tilt at the capture time (from
    the autopilot's attitude) and ``T_body_cam`` the mount: the pose is first
    rotated into the gravity-aligned frame (``control.attitude.level_T_cam_marker``).
    Without them the camera is taken as level. Either way the marker's own
    normal is not trusted for position: at 2.5 m a 3 deg normal error would
    move the estimated position by 13 cm, while the autopilot's attitude is
    good to a fraction of a degree.
    """
    T = det.T_cam_marker
    if R_level_body is not None:
        if T_body_cam is None:
            raise ValueError("levelling with an attitude needs the mount T_body_cam")
        T = level_T_cam_marker(T, R_level_body, T_body_cam)
    yaw = math.atan2(T[1, 0], T[0, 0]) if det.yaw_observable else 0.0
    return make_T(rot_z(yaw), T[:3, 3])


class MarkerPlanner:
    """Which marker to show: the marker controller (dynamic) or the strategy's fixed one."""

    def __init__(self, camera, screen, config: PipelineConfig) -> None:
        self.config = config
        mcfg = replace(config.marker, id_banks=config.id_banks)
        if config.max_marker_mm is not None and mcfg.whycon_outer_mm is None:
            probe = MarkerController(camera, screen, mcfg)
            outer = min(config.max_marker_mm, probe.max_whycon_outer_mm)
            mcfg = replace(mcfg, whycon_outer_mm=outer)
        self.controller = MarkerController(camera, screen, mcfg)

    def initial_command(self, now_s: float, height_m: float | None = None) -> MarkerCommand | None:
        height_m = height_m if self.config.strategy == "dynamic" else None
        return self._strategy_filter(self.controller.update(None, now_s, height_m=height_m))

    def update_controller(
        self, distance_m: float | None, now_s: float, height_m: float | None = None
    ) -> MarkerCommand | None:
        strategy = self.config.strategy
        if strategy != "dynamic":
            return None  # a static marker never changes
        return self.controller.update(distance_m, now_s, height_m=height_m)

    def _strategy_filter(self, cmd: MarkerCommand | None) -> MarkerCommand | None:
        strategy = self.config.strategy
        if strategy == "static_aruco":
            # The paper's static ArUco baseline: one board at the largest size, always.
            model, displayed, bank = self.controller.largest_board_specs()
            bank = bank if self.config.id_banks else None
            return MarkerCommand(cmd.config_id, displayed, model, bank, cmd.state, "static ArUco")
        return cmd


class ConfigPairing:
    """Which config a frame shows (the a(t) timeline, id banks) and the detection with its model."""

    def __init__(
        self, camera, config: PipelineConfig, banks, screen_size_mm: tuple | None = None
    ) -> None:
        self.camera = camera
        self.config = config
        self.banks = banks
        #: The display area the markers are drawn on (a WhyCon model's surround).
        self.screen_size_mm = screen_size_mm
        margin = (
            timeline_margin_s(
                config.capture_time_error_s, config.clock_sync_error_s, config.panel_response_s
            )
            + config.sensing_window_s
        )
        self.timeline = MarkerTimeline(
            config.timing,
            frame_period_s=config.frame_period_s,
            margin_s=margin,
            id_banks=config.id_banks,
        )
        self._margin_s = margin
        self._recent: list[tuple[MarkerCommand, float]] = []  # (command, t0), newest last
        self._tb: dict[int, float] = {}  # config id -> presented time (station time)
        self._whycon = None
        self._aruco = None
        self._models: dict[int, tuple[object, object]] = {}  # config id -> (spec, model)
        #: The first config ever sent and when it was presented: before it the screen
        #: was blank, and a blank screen's only "detections" are false ones.
        self._first_config_id: int | None = None
        self._first_tb_s: float | None = None

    def presented_s(self, config_id: int) -> float | None:
        """When ``config_id`` was presented (station time, from its displayed-ack), if known."""
        return self._tb.get(config_id)

    def screen_maybe_blank(self, t_capture_s: float) -> bool:
        """Could the frame captured at ``t_capture_s`` show the blank screen from before
        the first config? True until that config's presented time is known, and for
        frames not surely captured after it (tb + margin): a bank tells two configs
        apart, not a config from a blank screen."""
        if self._first_tb_s is None:
            return True
        return t_capture_s < self._first_tb_s + self._margin_s

    @property
    def margin_s(self) -> float:
        """The timeline's margin around each presented time, s."""
        return self._margin_s

    def set_margin_s(self, margin_s: float) -> None:
        self._margin_s = margin_s
        self.timeline.margin_s = margin_s

    def commanded(self, cmd: MarkerCommand, t0_s: float) -> None:
        if self._first_config_id is None:
            self._first_config_id = cmd.config_id
        self.timeline.commanded(cmd.config_id, cmd.model_spec, t0_s, bank=cmd.bank)
        self._recent.append((cmd, t0_s))
        del self._recent[:-4]
        for k in list(self._tb):
            if k not in {c.config_id for c, _ in self._recent}:
                del self._tb[k]

    def display_event(self, event) -> None:
        if isinstance(event, ShowDisplayed):
            self._tb[event.config_id] = event.tb_s
            if event.config_id == self._first_config_id and self._first_tb_s is None:
                self._first_tb_s = event.tb_s
            try:
                self.timeline.displayed(event.config_id, event.tb_s, event.tc_s)
            except ValueError:
                pass  # a config the timeline forgot (too old): nothing to learn
        elif isinstance(event, ShowReceived):
            try:
                self.timeline.received(event.config_id, event.t_received_s)
            except ValueError:
                pass

    def perceive(self, image, t_capture_s: float, now_s: float):
        """Detect and pair: (detection or None, timeline Lookup or None, candidate ids).

        Without id banks the timeline decides first and only its model is
        searched for (an ambiguous frame is not even searched). With id banks
        every recent config's model is searched for and a detection that
        names its config is paired by name; one that names nothing falls
        back to the timeline's answer.
        """
        if not self.config.id_banks:
            lookup = self.timeline.lookup(t_capture_s, now_s)
            if lookup.ambiguous:
                return None, lookup, ()
            spec = lookup.model_spec
            det = self._detect(image, {lookup.config_id: spec}, t_capture_s)
            return det, (lookup if det is not None else None), (lookup.config_id,)
        if self.config.timing != "none" and self.screen_maybe_blank(t_capture_s):
            # The first config has no predecessor to be told apart from by its bank: the
            # screen before it was blank, where a detection that "names" config 0 (a
            # ring-like blob on the ground with the right ratio) is a false fix. Wait
            # for its displayed-ack once per landing (a few tens of ms). The detection is
            # still returned, unpaired: the latency estimator learns from when it came.
            cands = {c.config_id: c.model_spec for c, _ in self._recent}
            det = self._detect(image, cands, t_capture_s) if cands else None
            return det, None, tuple(cands)
        # Configs sent by the capture time (within the margin) may be on the frame,
        # except those a later config surely replaced by then (its tb + margin <= t).
        live = [(c, t0) for c, t0 in self._recent if t0 <= t_capture_s + self._margin_s]
        for i in range(len(live) - 1, -1, -1):
            tb = self._tb.get(live[i][0].config_id)
            if tb is not None and tb + self._margin_s <= t_capture_s:
                live = live[i:]
                break
        cands = {c.config_id: c.model_spec for c, _ in live}
        if not cands:
            return None, None, ()
        det = self._detect(image, cands, t_capture_s)
        if det is None:
            return None, None, tuple(cands)
        bank = self.banks.key_of_detection(
            det.family, marker_ids=det.markers_used, diameter_ratio=det.diameter_ratio
        )
        if bank is not None or det.config_id is not None:
            lookup = self.timeline.lookup(
                t_capture_s, now_s, detected_bank=bank, detected_config_id=det.config_id
            )
            if not lookup.ambiguous and self._model_used(det) not in (None, lookup.config_id):
                det = self._detect(image, {lookup.config_id: lookup.model_spec}, t_capture_s)
            return det, (lookup if det is not None else None), tuple(cands)
        lookup = self.timeline.lookup(t_capture_s, now_s)
        if not lookup.ambiguous and self._model_used(det) not in (None, lookup.config_id):
            # The detector measured with another candidate's model: measure again with the
            # model the timeline pairs, so the pose is never the wrong model's.
            det = self._detect(image, {lookup.config_id: lookup.model_spec}, t_capture_s)
        return det, (lookup if det is not None else None), tuple(cands)

    @staticmethod
    def _model_used(det: Detection):
        """The config whose model the detector measured the pose with (None: unknown)."""
        if "model_id" in det.extra:  # WhyCon
            return det.extra["model_id"]
        if det.config_id is None and det.extra.get("tied_configs"):
            return min(det.extra["tied_configs"])  # ArUco computes ties with the lowest id
        return det.config_id

    def _model_3d(self, config_id: int, spec):
        """``spec.model_3d()``, built once per config (specs are frozen; the same
        spec object gives the same model)."""
        hit = self._models.get(config_id)
        if hit is not None and hit[0] is spec:
            return hit[1]
        # A ring is drawn on the white display area: its model carries that area,
        # whose edge the far-range fit must model (``WhyConModel.surround_marker_m``).
        model = spec.model_3d(self.screen_size_mm) if isinstance(spec, WhyCon) else spec.model_3d()
        self._models[config_id] = (spec, model)
        if len(self._models) > 8:  # only the last few configs are ever searched for
            del self._models[next(iter(self._models))]
        return model

    def resight(self, frames_newest_first, det: Detection) -> list[float]:
        """The capture times of the frames, newest first, that show ``det``'s config at
        ``det``'s place, searched again with a copy of the detector state that found it.

        ``frames_newest_first``: (image, t_capture_s) of the frames just before
        ``det``'s, each of which gave no detection. A cold search sweeps its
        thresholds over several frames (a far, dim or blurred marker), so the
        first detection after a change can come frames after the change was
        first in view; a latency timed from it is late by as many frames, for
        as long as no other change comes (a whole hover). Stops at the first
        frame that does not show it. The detectors' own state is not touched.
        """
        k = det.config_id
        spec = next((c.model_spec for c, _ in reversed(self._recent) if c.config_id == k), None)
        detector = self._whycon if det.family == "whycon" else self._aruco
        if k is None or spec is None or detector is None or det.image_points_px is None:
            return []
        probe = copy.copy(detector)
        models = {k: self._model_3d(k, spec)}
        pts = np.asarray(det.image_points_px, dtype=np.float64).reshape(-1, 2)
        centre = pts.mean(axis=0)
        # The marker moves little between frames; a ring elsewhere is another blob.
        tol_px = max(8.0, 0.5 * float(np.ptp(pts, axis=0).max()))
        out: list[float] = []
        for image, t_capture_s in frames_newest_first:
            d = probe.detect(image, models, t_capture_s)
            if d is None or d.config_id != k or d.image_points_px is None:
                break
            c = np.asarray(d.image_points_px, dtype=np.float64).reshape(-1, 2).mean(axis=0)
            if float(np.hypot(*(c - centre))) > tol_px:
                break
            out.append(t_capture_s)
        return out

    def _detect(self, image, specs: dict, t_capture_s: float) -> Detection | None:
        whycon = {k: self._model_3d(k, s) for k, s in specs.items() if isinstance(s, WhyCon)}
        aruco = {k: self._model_3d(k, s) for k, s in specs.items() if isinstance(s, ArucoBoard)}
        det = None
        if aruco:
            det = self._detect_aruco(image, aruco, t_capture_s)
        if det is None and whycon:
            det = self._detect_whycon(image, whycon, t_capture_s)
        return det

    def load_detectors(self) -> None:
        """Build both detectors now (see ``StationPipeline.load_detectors``)."""
        self._whycon_detector()
        self._aruco_detector()

    # Built on first use: a host that never calls load_detectors (the fast simulator,
    # tests) pays the imports only for the family it meets.
    def _whycon_detector(self):
        if self._whycon is None:
            from dynmarker.vision.whycon import WhyConDetector

            self._whycon = WhyConDetector(self.camera)
        return self._whycon

    def _aruco_detector(self):
        if self._aruco is None:
            from dynmarker.vision.aruco import ArucoBoardDetector

            self._aruco = ArucoBoardDetector(self.camera)
        return self._aruco

    def _detect_whycon(self, image, models, t_capture_s):
        return self._whycon_detector().detect(image, models, t_capture_s)

    def _detect_aruco(self, image, models, t_capture_s):
        return self._aruco_detector().detect(image, models, t_capture_s)


class DisplayLinkState:
    """Whether the display link lets the vehicle come closer (descent allowed).

    Descent is held while the controlling display is down: the last confirmed
    marker is still on screen, so poses stay valid and the vehicle keeps
    centring, but no change could be confirmed, so it must not come closer.
    That hold ends when the display confirms a config again (ShowDisplayed).
    It is also held while a commanded change is overdue (the display policy's
    ChangeUnconfirmed: a frozen display), until the change is confirmed by a
    displayed-ack or by a detection that names that config (id banks).
    """

    def __init__(self, hold_unconfirmed: bool = True) -> None:
        self.hold_unconfirmed = hold_unconfirmed
        #: Set while the display link is down (station time it went): descent is held.
        self.display_down_since_s: float | None = None
        #: The overdue change (config id, t0), while unconfirmed: descent is held.
        self.unconfirmed: tuple[int, float] | None = None

    def on_event(self, event) -> None:
        if isinstance(event, DisplayDisconnected):
            self.display_down_since_s = event.t_s
        elif isinstance(event, ShowDisplayed):
            self.display_down_since_s = None  # a display is back and confirms what it shows
            u = self.unconfirmed
            if u is not None and (event.config_id == u[0] or event.t0_s > u[1]):
                self.unconfirmed = None
        elif isinstance(event, ChangeUnconfirmed) and self.hold_unconfirmed:
            self.unconfirmed = (event.config_id, event.t0_s)

    def on_named_detection(self, config_id: int) -> None:
        """A detection named ``config_id`` (id banks): it is on screen, confirmed."""
        if self.unconfirmed is not None and self.unconfirmed[0] == config_id:
            self.unconfirmed = None

    @property
    def descent_allowed(self) -> bool:
        return self.display_down_since_s is None and self.unconfirmed is None


class LandingPilot:
    """Landing logic + PBVS on the (levelled, virtual-camera, predicted) pose, and the
    operator's landing signal."""

    def __init__(
        self,
        T_body_cam,
        config: PipelineConfig,
        half_fov_min_rad: float | None = None,
        fx_px: float = 500.0,
    ) -> None:
        self.config = config
        self._fx_px = float(fx_px)
        lo = config.landing
        # The landing logic centres its camera over the marker; give it a virtual
        # camera on the body's vertical axis so the body (not the lens) is centred.
        p_cam_body = -T_body_cam[:3, :3].T @ T_body_cam[:3, 3]
        self._d_cam_vcam = np.array([p_cam_body[0], p_cam_body[1], 0.0])
        self.T_vcam_cam = make_T(np.eye(3), -self._d_cam_vcam)
        self.T_body_vcam = T_body_cam @ make_T(np.eye(3), self._d_cam_vcam)
        self.landing = LandingController(
            LandingConfig(
                hover_height_m=lo.hover_height_m,
                descent_speed_mps=lo.descent_speed_mps,
                centre_tolerance_m=lo.centre_tolerance_m,
                centre_tolerance_frac=lo.centre_tolerance_frac,
                touchdown_height_m=lo.touchdown_height_m,
                stale_after_s=lo.stale_after_s,
                lost_timeout_s=lo.lost_timeout_s,
                schedule=lo.schedule if lo.predictor else None,
                auto_land=False,
                gains=PbvsGains(lo.lambda_v, lo.lambda_w, lo.v_max_mps, lo.w_max_radps),
                T_body_cam=self.T_body_vcam,
            )
        )
        self.predictor = RelativePosePredictor() if lo.predictor else None
        self._mount_cam = MountTwist(T_body_cam)
        self._mount_vcam = MountTwist(self.T_body_vcam)
        self._centred_since: float | None = None
        self.T_body_cam = np.asarray(T_body_cam, dtype=np.float64)
        self.attitude = AttitudeTracker(config.attitude_tracking)
        self.n_attitude_fallbacks = 0
        window = lo.schedule.rate_window_s if lo.schedule is not None else 1.0
        self.fix_rate = FixRate(window)
        #: The newest fix: its capture time, whether its yaw is observable and whether
        #: the descent was held on it (the predicted poses between fixes inherit both).
        self._last_fix: tuple[float, bool, bool] | None = None
        #: The search when nothing is acquired (None: none configured).
        self.search: SearchController | None = None
        if lo.search is not None:
            scfg = lo.search
            if half_fov_min_rad is not None:
                scfg = replace(scfg, half_fov_min_rad=half_fov_min_rad)
            self.search = SearchController(scfg)
        self._t_first_step_s: float | None = None
        #: Beacon fixes never carry the vehicle below this height, m (the pipeline sets it).
        self.beacon_floor_m = 0.0
        #: Whether the newest fix came from the beacon.
        self._last_fix_beacon = False
        self.n_beacon_fixes_flown = 0
        #: Beacon fixes refused by the innovation gate, and how many in a row now.
        self.n_beacon_fixes_gated = 0
        self._gated_in_row = 0
        #: The horizontal body velocity last commanded (the beacon's slew limit), and when.
        self._v_xy_last: tuple[float, float, float] | None = None
        #: Steps whose descent was held because only the beacon had been seen at or
        #: below the floor (waiting for WhyCon).
        self.n_beacon_floor_holds = 0

    def _search_step(
        self, res: StepResult, now_s: float, *, fix: bool, seen: bool, state, height_m=None
    ) -> None:
        """Nothing acquired for a while: the search flies instead of the landing logic.

        "Nothing" means no detection at all, paired or not, on frames the timeline
        let the detector look at: a marker in view whose config the display never
        confirmed is not searched for (moving away from it would not help; the
        vehicle holds, as without a search)."""
        if self._t_first_step_s is None or seen:
            self._t_first_step_s = now_s
        search = self.search
        if search is None:
            return
        if search.phase is None:
            waited = now_s - self._t_first_step_s
            if state != LandingState.ACQUIRE or waited < self.config.landing.search_after_s:
                return
            search.start(now_s, height_m)
        if search.phase == SearchPhase.FOUND:
            return
        sout = search.step(now_s, fix=fix)
        if sout.phase == SearchPhase.FOUND:
            return  # this step's fix: the landing logic has it from here on
        # The search frame is the level body frame where it began, the yaw held: the
        # velocity goes to the body as it is.
        v_b = np.array(sout.v_mps, dtype=np.float64)
        res.v_body_mps = v_b
        res.yaw_rate_radps = 0.0
        v_cam, w_cam = self._mount_cam.to_camera_xyz(tuple(v_b.tolist()), (0.0, 0.0, 0.0))
        res.v_cam_mps, res.omega_cam_radps = np.array(v_cam), np.array(w_cam)
        res.phase = sout.phase.value
        res.land = sout.land
        res.descending = False
        res.control_reason = sout.reason

    def _beacon_slew(self, v_b: np.ndarray, now_s: float) -> np.ndarray:
        """The horizontal command moved towards ``v_b`` by at most the beacon's
        acceleration since the last step (body FLU, m/s)."""
        if self._v_xy_last is None:
            vx0, vy0, dt = 0.0, 0.0, 1.0 / 30.0
        else:
            vx0, vy0, t0 = self._v_xy_last
            dt = max(0.0, now_s - t0)
        dv = np.array([v_b[0] - vx0, v_b[1] - vy0])
        lim = self.config.landing.beacon_accel_mps2 * dt
        n = float(np.hypot(*dv))
        if n > lim:
            dv *= lim / n
        return np.array([vx0 + dv[0], vy0 + dv[1], v_b[2]])

    def search_summary(self) -> dict:
        """What the search did, for a run's summary."""
        s = self.search
        if s is None:
            return {"configured": False}
        return {
            "configured": True,
            "policy": s.config.policy.value,
            "started_s": s.t_start_s,
            "ended_s": s.t_end_s,
            "outcome": None if s.phase is None else s.phase.value,
            "patterns_completed": s.n_patterns,
        }

    def _scheduled(self) -> bool:
        return self.predictor is not None and self.config.landing.schedule is not None

    def _predicted_pose(self, now_s: float) -> PoseInput:
        """The predictor's pose at ``now_s`` from the newest fix, with its worth."""
        t_fix, yaw_observable, _ = self._last_fix
        pred = self.predictor.predict(now_s)
        T_use = pred.T_cam_marker
        if not yaw_observable:
            T_use = make_T(np.eye(3), T_use[:3, 3])
        if not self._scheduled():
            return PoseInput(T_use, t_fix, yaw_observable=yaw_observable)
        P = pred.covariance
        sigma_xy_m = math.sqrt(max(P[0, 0], P[1, 1], 0.0))
        return PoseInput(
            T_use,
            t_fix,
            yaw_observable=yaw_observable,
            fix_rate_hz=self.fix_rate.rate_hz(now_s),
            sigma_xy_m=sigma_xy_m,
        )

    def level(self, res: StepResult, det: Detection) -> tuple[np.ndarray, bool]:
        """The levelled pose of a paired detection, and whether the descent must hold.

        Fills ``res.attitude_status``, ``levelled_by``, ``tilt_est_deg``.
        """
        if self.config.attitude == "none":
            res.levelled_by = "assumed"
            return levelled_T_cam_marker(det), False
        att: AttitudeLookup = self.attitude.lookup(res.t_capture_s)
        res.attitude_status = att.status
        if att.usable:
            res.levelled_by = "telemetry"
            res.tilt_est_deg = att.tilt_deg
            return levelled_T_cam_marker(det, att.R_level_body_flu, self.T_body_cam), False
        self.n_attitude_fallbacks += 1
        if det.yaw_observable:
            # A 6-DoF board: the screen lies level, so its normal gives the tilt.
            R = R_level_body_from_marker(det.T_cam_marker[:3, :3], self.T_body_cam[:3, :3])
            res.levelled_by = "marker"
            res.tilt_est_deg = math.degrees(math.acos(max(-1.0, min(1.0, R[2, 2]))))
            # Good enough to keep centring on, not to come down on: a board's normal
            # is noisy frame to frame, and its error feeds back through the tilt.
            return levelled_T_cam_marker(det, R, self.T_body_cam), True
        res.levelled_by = "assumed"
        return levelled_T_cam_marker(det), True

    def _fly_beacon(self, res: StepResult, now_s: float) -> PoseInput | None:
        """A placed beacon fix as a measurement: the screen's position in the levelled
        camera frame, yaw unknown (as WhyCon's), fused with its own, larger noise.
        None when the innovation gate refuses it."""
        obs = res.beacon
        p = np.asarray(obs.p_lcam_marker_m, dtype=np.float64)
        T_level = make_T(np.eye(3), p)
        T_vcam = T_level.copy()
        T_vcam[:3, 3] -= self._d_cam_vcam
        # Horizontal: the bearing's error (about a pixel, more with blur) times the
        # distance plus the height's error times the offset; vertical: the height's.
        d = float(np.linalg.norm(p))
        lateral = float(math.hypot(p[0], p[1]))
        s_xy = 0.01 + 2.0 * d / self._fx_px + 0.03 * lateral
        s_z = 0.02 + 0.02 * float(p[2])
        if self.predictor is not None and self._gate_refuses(T_vcam, res.t_capture_s, s_xy):
            return None
        res.T_levelled_cam_marker = T_level
        res.levelled_by = "telemetry"
        res.beacon_flown = True
        self.n_beacon_fixes_flown += 1
        if self.predictor is None:
            return PoseInput(T_vcam, res.t_capture_s, yaw_observable=False)
        self.predictor.update(
            T_vcam, res.t_capture_s, yaw_observable=False, pos_noise_m=(s_xy, s_xy, s_z)
        )
        self.fix_rate.on_fix(res.t_capture_s)
        self._last_fix = (res.t_capture_s, False, False)
        self._last_fix_beacon = True
        return self._predicted_pose(now_s)

    def _gate_refuses(self, T_vcam: np.ndarray, t_capture_s: float, s_xy: float) -> bool:
        """Is this beacon fix too far from the prediction at its capture time?"""
        pred = self.predictor
        if not pred.initialised or self._last_fix is None:
            return False
        at = pred.predict(max(t_capture_s, pred.t_s))
        P = at.covariance
        # p_marker_cam = -t_cam_marker for the level, yaw-free pose.
        k = self.config.landing.beacon_gate_sigma
        for i in (0, 1):
            innov = -float(T_vcam[i, 3]) - float(at.p_marker_cam_m[i])
            if innov * innov > k * k * (P[i, i] + s_xy * s_xy):
                self._gated_in_row += 1
                if self._gated_in_row > self.config.landing.beacon_gate_max:
                    # The fixes agree with each other, not with the estimate: the
                    # estimate is off. Start it again from this fix.
                    self.predictor = RelativePosePredictor()
                    break
                self.n_beacon_fixes_gated += 1
                return True
        self._gated_in_row = 0
        return False

    def control(
        self,
        res: StepResult,
        det: Detection | None,
        now_s: float,
        *,
        descent_allowed: bool,
        height_now_m: float | None = None,
    ) -> None:
        """Landing logic + PBVS on the (levelled, virtual-camera, predicted) pose.

        Without a paired detection a placed beacon fix (``res.beacon`` with a
        position) is the measurement; its descent stops at ``beacon_floor_m``."""
        lo = self.config.landing
        pose = None
        hold = False
        beacon_ok = (
            det is None and res.beacon is not None and res.beacon.p_lcam_marker_m is not None
        )
        if beacon_ok:
            pose = self._fly_beacon(res, now_s)
            if pose is None and self._scheduled() and self._last_fix is not None:
                pose = self._predicted_pose(now_s)  # refused: fly on the prediction
        elif det is not None:
            self._last_fix_beacon = False
            T_level, hold = self.level(res, det)
            res.T_levelled_cam_marker = T_level
            # = T_vcam_cam @ T_level: T_vcam_cam is a pure translation.
            T_vcam = T_level.copy()
            T_vcam[:3, 3] -= self._d_cam_vcam
            T_use = T_vcam
            if self.predictor is not None:
                self.predictor.update(T_vcam, res.t_capture_s, yaw_observable=det.yaw_observable)
                self.fix_rate.on_fix(res.t_capture_s)
                self._last_fix = (res.t_capture_s, det.yaw_observable, hold)
                pose = self._predicted_pose(now_s)
            else:
                pose = PoseInput(T_use, res.t_capture_s, yaw_observable=det.yaw_observable)
        elif self._scheduled() and self._last_fix is not None:
            # No fix in this frame: fly on the prediction from the newest one (the
            # landing logic bounds how old it may be, the schedule how fast to descend).
            hold = self._last_fix[2]
            pose = self._predicted_pose(now_s)
        res.attitude_hold = hold
        floor_hold = False
        if pose is not None and det is None and self._last_fix_beacon:
            # Only the beacon: its position rests on the height report, so it brings
            # the vehicle down to where WhyCon takes over and no lower.
            if float(pose.T_cam_marker[2, 3]) <= self.beacon_floor_m:
                floor_hold = True
                self.n_beacon_floor_holds += 1
        if pose is not None:
            res.fix_rate_hz = pose.fix_rate_hz
            res.sigma_xy_m = pose.sigma_xy_m
            res.fix_age_s = now_s - pose.t_capture_s
        out = self.landing.step(
            now_s, pose, descent_allowed=descent_allowed and not hold and not floor_hold
        )
        # The operator's landing signal, once tracking is stable.
        if (
            lo.land_after_centred_s is not None
            and not self.landing.land_requested
            and out.state == LandingState.TRACK
            and out.lateral_error_m is not None
        ):
            tol = lo.centre_tolerance_m + lo.centre_tolerance_frac * (out.height_m or 0.0)
            # At the hover height: within 0.3 m, or 10 % of it high up. Tracking high
            # up never climbs (``LandingConfig.climb_ceiling_m``: a far marker's depth
            # reads short, up to 20 % at 6 px), so there any height below it will do.
            near_hover = max(0.3, 0.1 * lo.hover_height_m)
            dh = (out.height_m or 0.0) - lo.hover_height_m
            no_climb = lo.hover_height_m >= self.landing.config.climb_ceiling_m
            at_hover = dh < near_hover if no_climb else abs(dh) < near_hover
            if out.lateral_error_m <= tol and at_hover:
                self._centred_since = self._centred_since if self._centred_since else now_s
                if now_s - self._centred_since >= lo.land_after_centred_s:
                    self.landing.request_landing()
            else:
                self._centred_since = None
        v_b = np.asarray(out.v_body_mps, dtype=np.float64)
        if floor_hold and v_b[2] < 0.0:
            # Tracking servos the height too: at the beacon's floor it must not go lower.
            v_b = np.array([v_b[0], v_b[1], 0.0])
        if det is None and self._last_fix_beacon and pose is not None:
            v_b = self._beacon_slew(v_b, now_s)
        self._v_xy_last = (float(v_b[0]), float(v_b[1]), now_s)
        v_b_xyz = tuple(v_b.tolist())
        w_b_xyz = (0.0, 0.0, float(out.yaw_rate_radps))
        res.v_body_mps = v_b
        res.yaw_rate_radps = float(out.yaw_rate_radps)
        v_cam, w_cam = self._mount_cam.to_camera_xyz(v_b_xyz, w_b_xyz)
        res.v_cam_mps, res.omega_cam_radps = np.array(v_cam), np.array(w_cam)
        res.phase = out.state.value
        res.land = bool(out.land)
        res.height_est_m = out.height_m
        res.control_reason = out.reason
        if hold and out.reason.startswith("descent held"):
            res.control_reason = f"descent held: attitude {res.attitude_status}"
        elif floor_hold and out.reason.startswith("descent held"):
            res.control_reason = "descent held: beacon floor, waiting for WhyCon"
        res.descending = out.state == LandingState.DESCEND and out.reason.startswith("descending")
        self._search_step(
            res,
            now_s,
            fix=det is not None or beacon_ok,
            # an invalidated frame was not even searched: not "nothing seen"
            seen=res.detection is not None or res.invalidated or beacon_ok,
            state=out.state,
            height_m=height_now_m,
        )
        if self.predictor is not None and self.predictor.initialised and pose is not None:
            # The command in the marker frame, for the predictor's next propagation.
            R_vcam_marker, _ = split_T(pose.T_cam_marker)
            v_vcam, w_vcam = self._mount_vcam.to_camera_xyz(v_b_xyz, w_b_xyz)
            # R_marker_vcam @ x = R_vcam_markerᵀ @ x
            v_marker = matT_vec(R_vcam_marker, v_vcam)
            yaw_rate_marker = matT_vec(R_vcam_marker, w_vcam)[2]
            self.predictor.commanded(now_s, np.array(v_marker), yaw_rate_marker)
