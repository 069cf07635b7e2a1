"""The closed loop, fast mode: virtual clock, protocol sessions over a virtual network.

Everything runs as events on one ``VirtualClock`` (station time): the vehicle
integrates at ``physics_hz``; the camera captures at its frame rate, each
frame reaching the station through the world's ``VideoLink`` (latency,
heavy-tailed jitter, stalls and bursts, drops; in order);
the station's ``StationPipeline`` processes it (``pose_compute_s`` later) and
its command reaches the vehicle after the command latency; its shows go
through the real ``StationSession`` → link → real ``DisplaySession`` of a
``VirtualDisplay`` that presents them at its refresh ticks, and its acks
come back the same way. The real-time mode (``realtime.py``) runs the same
pipeline and world against a real headless agent over WebSockets.

Deterministic for a seed: every random draw comes from generators seeded
from the scenario's seed, and events at one instant run in schedule order.

The truth boundary (issue 12): the pipeline is built from operator
configuration only (the nominal latency prior, the station's own calibrated
camera model, the screen the display declared) and is given only
observations (``sim.observations.CameraFrame``: image + arrival time, and
the display's protocol messages). Capture times, latency and margins are the
station's estimates (``station.video_timing``); the world's truth goes only
to the ``LandingRecorder`` (the scorer).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from dynmarker.geometry.camera import preset as camera_preset
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.protocol.events import (
    AckRefused,
    ChangeUnconfirmed,
    DisplayConnected,
    DisplayDisconnected,
    ErrorReceived,
    ProtocolViolation,
    ShowDisplayed,
    ShowNotShown,
    ShowRejected,
)
from dynmarker.protocol.station_session import StationSession, StationTimings
from dynmarker.sim.calibration_error import station_camera
from dynmarker.sim.faults import Faults
from dynmarker.sim.metrics import (
    ChangeRecord,
    FrameTruth,
    Metrics,
    summarize,
    yaw_of_R_cam_marker_deg,
)
from dynmarker.sim.observations import CameraFrame
from dynmarker.sim.scenarios import Scenario
from dynmarker.sim.telemetry import AutopilotTelemetry, TelemetryParams
from dynmarker.sim.vehicle import Vehicle, VelocityCommand, screen_pose
from dynmarker.sim.video_link import VideoLink
from dynmarker.sim.virtual_clock import VirtualClock
from dynmarker.sim.virtual_net import Link, LinkParams
from dynmarker.sim.world import CameraRig, DisplayHistory, VirtualDisplay
from dynmarker.station.pipeline import (
    PipelineConfig,
    StationPipeline,
    StepResult,
    levelled_T_cam_marker,
)
from dynmarker.station.runlog import RunLog
from dynmarker.station.sim_telemetry import deliver as deliver_telemetry
from dynmarker.station.sim_virtual_displays import VirtualDisplayHub
from dynmarker.station.video_timing import NOMINAL_VIDEO_LATENCY_S, FrameStamp, VideoTiming


@dataclass
class SimOptions:
    """How to run one landing (the scenario says which rig and where it starts)."""

    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    faults: Faults = field(default_factory=Faults)
    physics_hz: float = 200.0
    #: After touchdown, keep simulating this long (the vehicle must stay put).
    after_touchdown_s: float = 0.3
    #: A descent resting on a newest fix older than this (true capture to command) is
    #: unsafe, s; high up the bound grows to ``max_pose_age_per_m_s`` per metre of
    #: true height (what a stale estimate risks is a drift against the acceptance
    #: radius, which grows with height).
    max_pose_age_s: float = 0.5
    max_pose_age_per_m_s: float = 0.1
    #: Give up when no pose was ever paired within this long (never acquired).
    acquire_timeout_s: float | None = 15.0
    run_dir: Path | None = None
    log_frames: bool = True
    video: bool = False
    #: Called about once per simulated second with a status dict.
    progress: Callable[[dict], None] | None = None
    #: The operator's nominal video latency, s: the station's belief until it has
    #: measured the latency from marker changes (as ``run --video-latency-ms auto``).
    video_latency_prior_s: float = NOMINAL_VIDEO_LATENCY_S
    #: The autopilot's ATTITUDE/TIMESYNC stream (used when the pipeline levels with it).
    telemetry: TelemetryParams = field(default_factory=TelemetryParams)


@dataclass
class SimResult:
    summary: dict
    metrics: Metrics
    log: RunLog
    wall_s: float


class LandingRecorder:
    """Turns pipeline results and ground truth into frame records, log lines and metrics."""

    def __init__(self, scenario: Scenario, rig: CameraRig, log: RunLog, options: SimOptions):
        self.scenario = scenario
        self.rig = rig
        self.log = log
        self.options = options
        self.metrics = Metrics()
        self.video = None
        self._last_progress_s = -math.inf
        self._status: dict = {}
        #: Subtracted from every station time recorded (real time: the run's start).
        self.t_offset_s = 0.0
        self._inv_cache: tuple[bytes, np.ndarray] | None = None
        #: The newest paired fix: its true capture time and whether it was of the
        #: wrong model (the descents between fixes rest on it).
        self._last_fix: tuple[float, bool] | None = None

    def _inv(self, T: np.ndarray) -> np.ndarray:
        """np.linalg.inv of the camera mount, kept while the mount stays the same."""
        key = np.asarray(T, dtype=np.float64).tobytes()
        if self._inv_cache is None or self._inv_cache[0] != key:
            self._inv_cache = (key, np.linalg.inv(T))
        return self._inv_cache[1]

    def open_video(self, run_dir: Path, fps: float, camera) -> None:
        from dynmarker.station.video import FrameVideo

        self.video = FrameVideo(run_dir / "camera", fps, camera)

    def on_sent(self, cmd, seq: int, t0_s: float) -> None:
        t0_s -= self.t_offset_s
        self.metrics.changes[cmd.config_id] = ChangeRecord(cmd.config_id, cmd.model_spec.kind, t0_s)
        self.log.write(
            "show",
            t0_s,
            seq=seq,
            config_id=cmd.config_id,
            reason=cmd.reason,
            spec=cmd.displayed_spec,
            model_spec=cmd.model_spec,
        )

    def on_displayed(self, ev: ShowDisplayed, tb_true_s: float | None) -> None:
        off = self.t_offset_s
        tb_true = None if tb_true_s is None else tb_true_s - off
        ch = self.metrics.changes.get(ev.config_id)
        if ch is not None and ch.tb_s is not None:
            # The same config shown again (re-sent after a reconnect): not a change.
            self.log.write("redisplayed", ev.tc_s - off, seq=ev.seq, config_id=ev.config_id)
            return
        self.metrics.marker_changes_displayed += 1
        if ch is not None:
            # t0 as the protocol defines it (the show's first transmission, the session's
            # clock), so the summary's delay statistics are those of the "change" records.
            ch.t0_s = ev.t0_s - off
            ch.tb_s, ch.tc_s, ch.tb_true_s = ev.tb_s - off, ev.tc_s - off, tb_true
        self.log.write(
            "change",
            ev.tc_s - off,
            seq=ev.seq,
            config_id=ev.config_id,
            t0_s=ev.t0_s - off,
            tb_s=ev.tb_s - off,
            tc_s=ev.tc_s - off,
            tb_true_s=tb_true,
            d_ms_s=ev.d_ms_s,
            d_mu_s=ev.d_mu_s,
            clock_offset_s=ev.clock_offset_s,
            clock_rtt_s=ev.clock_rtt_s,
            retransmits=ev.retransmits,
        )

    def on_frame(
        self,
        res: StepResult,
        *,
        t_capture_true_s: float,
        T_cam_marker_true: np.ndarray,
        p_world_m: np.ndarray,
        config_on_screen: int | None,
        family_on_screen: str | None,
        image: np.ndarray | None,
        T_world_marker: np.ndarray,
        T_body_cam: np.ndarray,
        latency_true_s: float | None = None,
        latency_est_s: float | None = None,
        configs_in_frame: tuple[int | None, ...] | None = None,
    ) -> FrameTruth:
        off = self.t_offset_s
        t_ready_s, t_capture_est_s = res.t_s - off, res.t_capture_s - off
        t_capture_true_s -= off
        yaw_true = yaw_of_R_cam_marker_deg(T_cam_marker_true[:3, :3])
        est_p = None
        est_yaw = None
        if res.beacon_flown and res.T_levelled_cam_marker is not None:
            T_inv = np.linalg.inv(res.T_levelled_cam_marker)
            T_world_body_est = T_world_marker @ T_inv @ self._inv(T_body_cam)
            est_p = tuple(float(v) for v in T_world_body_est[:3, 3])
        elif res.T_cam_marker is not None and res.detection is not None:
            # Body origin in the world as the controller saw it (the levelled pose;
            # the screen's pose is known).
            T_level = res.T_levelled_cam_marker
            if T_level is None:
                T_level = levelled_T_cam_marker(res.detection)
            T_world_body_est = T_world_marker @ np.linalg.inv(T_level) @ self._inv(T_body_cam)
            est_p = tuple(float(v) for v in T_world_body_est[:3, 3])
            if res.detection is not None and res.detection.yaw_observable:
                est_yaw = yaw_of_R_cam_marker_deg(res.T_cam_marker[:3, :3])
        # A frame that straddled a refresh shows two configs: its pose is of the
        # wrong model unless the one it was paired with was among them.
        on_screen = (config_on_screen,) if configs_in_frame is None else configs_in_frame
        wrong = res.config_id is not None and res.config_id not in on_screen
        if res.config_id is not None:
            self._last_fix = (t_capture_true_s, wrong)
        elif res.beacon_flown:
            # A beacon fix names its config by its code: wrong unless that one was shown.
            self._last_fix = (t_capture_true_s, res.beacon.config_id not in on_screen)
        unsafe = res.descending and self._unsafe(t_ready_s, float(p_world_m[2]))
        f = FrameTruth(
            t_capture_s=t_capture_true_s,
            t_capture_est_s=t_capture_est_s,
            t_ready_s=t_ready_s,
            config_on_screen=config_on_screen,
            family_on_screen=family_on_screen,
            paired_config=res.config_id,
            detected=res.detection is not None,
            invalidated=res.invalidated,
            wrong_model=wrong,
            p_world_m=tuple(float(v) for v in p_world_m),
            yaw_error_deg=yaw_true,
            est_p_world_m=est_p,
            est_yaw_error_deg=est_yaw,
            phase=res.phase,
            family_paired=res.family,
            descending=res.descending,
            unsafe_descent=unsafe,
            latency_true_s=latency_true_s,
            latency_est_s=latency_est_s,
        )
        self.metrics.add_frame(f)
        if self.options.log_frames:
            self.log.write(
                "frame",
                t_ready_s,
                t_capture_s=t_capture_true_s,
                t_capture_est_s=t_capture_est_s,
                on_screen=config_on_screen,
                family_on_screen=family_on_screen,
                candidates=list(res.candidates),
                detected=res.detection is not None,
                detected_family=None if res.detection is None else res.detection.family,
                detection_names=None if res.detection is None else res.detection.config_id,
                paired=res.config_id,
                invalidated=res.invalidated,
                wrong_model=wrong,
                descending=res.descending,
                unsafe_descent=unsafe,
                p_world_m=p_world_m,
                yaw_deg=yaw_true,
                est_p_world_m=est_p,
                est_yaw_deg=est_yaw,
                phase=res.phase,
                v_body_mps=res.v_body_mps,
                yaw_rate_radps=res.yaw_rate_radps,
                attitude=res.attitude_status,
                levelled_by=res.levelled_by,
                tilt_est_deg=res.tilt_est_deg,
                fix_rate_hz=res.fix_rate_hz,
                sigma_xy_m=res.sigma_xy_m,
                fix_age_s=res.fix_age_s,
                beacon_flown=res.beacon_flown,
                height_report_m=res.height_report_m,
                height_status=res.height_status,
                reason=res.control_reason,
            )
        if self.video is not None and image is not None:
            dets = [res.detection] if res.detection is not None else []
            text = f"t={res.t_s:5.1f}s z={p_world_m[2]:4.2f}m {res.phase} {res.family or '-'}"
            self.video.add(image, dets, text)
        self._status = {
            "t_s": t_ready_s,
            "z_m": float(p_world_m[2]),
            "xy_error_m": float(math.hypot(p_world_m[0], p_world_m[1])),
            "yaw_error_deg": yaw_true,
            "family": family_on_screen,
            "phase": res.phase,
        }
        if self.options.progress is not None and t_ready_s - self._last_progress_s >= 1.0:
            self._last_progress_s = t_ready_s
            self.options.progress(dict(self._status))
        return f

    def _unsafe(self, t_ready_s: float, height_m: float) -> bool:
        """Is a descent commanded at ``t_ready_s`` unsafe? When it rests on no fix, on
        a wrong-model one, or on one older than the bound at this height (truth)."""
        if self._last_fix is None:
            return True
        t_fix, wrong = self._last_fix
        opt = self.options
        bound = max(opt.max_pose_age_s, opt.max_pose_age_per_m_s * height_m)
        return wrong or t_ready_s - t_fix > bound

    def finish(
        self,
        vehicle: Vehicle,
        T_world_marker: np.ndarray,
        duration_s: float,
        extra: dict,
        T_cam_marker_final: np.ndarray,
    ) -> dict:
        p = vehicle.state.p_world_m - T_world_marker[:3, 3]
        landed = vehicle.touchdown_t_s is not None
        summary = summarize(
            self.metrics,
            landed=landed,
            touchdown_t_s=vehicle.touchdown_t_s,
            duration_s=vehicle.touchdown_t_s if landed else duration_s,
            final_p_world_m=p,
            final_yaw_error_deg=yaw_of_R_cam_marker_deg(T_cam_marker_final[:3, :3]),
            extra=extra,
        )
        if self.video is not None:
            self.video.close()
            if self.video.path is not None:
                summary["video"] = str(self.video.path)
        return summary


def build_world(scenario: Scenario, options: SimOptions, screen=None):
    """The parts both modes share: camera, screen, vehicle, rig, pipeline.

    ``camera`` is the station's calibrated model of the lens (the rig renders
    with the true one, ``rig.camera``). ``screen``: the display's real screen
    geometry (a browser page says its own); default the scenario's preset.
    Nothing of the scenario's video timing, calibration or display clock goes
    into the pipeline: its capture-time error starts at the configured prior
    and is replaced by what ``VideoTiming`` measures.
    """
    true_camera = camera_preset(scenario.camera)
    camera = station_camera(true_camera, scenario.calibration_error, scenario.seed)
    if screen is None:
        screen = screen_preset(scenario.screen).geometry()
    T_world_marker = screen_pose()
    vehicle = Vehicle(
        scenario.start_p_world_m,
        scenario.start_yaw_rad,
        scenario.vehicle,
        scenario.wind,
        seed=scenario.seed,
    )
    rig = CameraRig(true_camera, screen, T_world_marker, scenario.image, seed=scenario.seed)
    pcfg = options.pipeline
    landing = replace(pcfg.landing, hover_height_m=scenario.hover_height_m)
    pcfg = replace(
        pcfg,
        landing=landing,
        # The camera's nominal frame rate: the operator configures it.
        frame_period_s=1.0 / scenario.camera_fps,
        max_marker_mm=pcfg.max_marker_mm or scenario.max_marker_mm,
        # A gimballed camera is level: nothing to level with.
        attitude="none" if scenario.vehicle.gimbal else pcfg.attitude,
        # The camera's declared settings (its configuration, not the world's truth).
        sensing_window_s=scenario.image.sensor.window_s,
    )
    pipeline = StationPipeline(camera, screen, vehicle.params.T_body_cam, pcfg)
    return camera, screen, T_world_marker, vehicle, rig, pipeline


class SimBase:
    """What both modes set up alike: the world's parts as attributes, and the run's records."""

    def _build_world(self, scenario: Scenario, options: SimOptions, screen=None) -> None:
        (
            self.camera,
            self.screen,
            self.T_world_marker,
            self.vehicle,
            self.rig,
            self.pipeline,
        ) = build_world(scenario, options, screen=screen)
        cfg = self.pipeline.config
        self.video_timing = VideoTiming(
            cfg.frame_period_s,
            prior_latency_s=options.video_latency_prior_s,
            prior_capture_error_s=cfg.capture_time_error_s,
        )

    def _stamp_and_process(self, frame: CameraFrame, now_s: float) -> tuple[StepResult, FrameStamp]:
        """The station's step for one observed frame: stamp it with the believed capture
        time, run the pipeline, learn from the result, update the timeline's margin."""
        vt = self.video_timing
        stamp = vt.stamp(frame.t_arrive_s)
        res = self.pipeline.process_frame(frame.image, stamp.t_capture_s, now_s)
        if res.detection is not None:
            vt.on_named_detection(stamp, res.detection.config_id, res.first_sighting_t_capture_s)
        self.pipeline.set_timing_errors(vt.capture_time_error_s(), vt.clock_sync_error_s())
        return res, stamp

    def _note_search(self, t_log_s: float) -> bool:
        """Log the search's start and end once each; True when it was aborted (the
        attempt is given up: the operator takes over)."""
        search = self.pipeline.pilot.search
        if search is None:
            return False
        if search.phase is not None and not getattr(self, "_search_logged", False):
            self._search_logged = True
            self.log.write("search", t_log_s, event="start", policy=search.config.policy.value)
        if search.t_end_s is not None and not getattr(self, "_search_end_logged", False):
            self._search_end_logged = True
            self.log.write("search", t_log_s, event="end", outcome=search.phase.value)
            return search.phase.value == "search_aborted"
        return False

    def _station_extra(self) -> dict:
        """The summary's fields both modes give alike: the search and the beacon."""
        return {
            "search": self.pipeline.pilot.search_summary(),
            "beacon": self.pipeline.beacon_summary(),
        }

    def _start_records(self, scenario: Scenario, options: SimOptions) -> None:
        self.log = RunLog(options.run_dir)
        self.recorder = LandingRecorder(scenario, self.rig, self.log, options)
        if options.video and options.run_dir is not None:
            self.recorder.open_video(options.run_dir, scenario.camera_fps, self.camera)


class FastSim(SimBase):
    """One landing in fast mode. ``run()`` returns its SimResult."""

    def __init__(self, scenario: Scenario, options: SimOptions | None = None) -> None:
        self.scenario = scenario
        self.options = options or SimOptions()
        sc, opt = scenario, self.options
        self._build_world(sc, opt)
        self._start_records(sc, opt)
        self.clock = VirtualClock()
        root = np.random.default_rng([sc.seed, 0x51])
        self._rng_video = np.random.default_rng(root.integers(2**63))
        rng_net = np.random.default_rng(root.integers(2**63))
        self.video_link = VideoLink(sc.video_link, np.random.default_rng(root.integers(2**63)))
        rng_display = np.random.default_rng(root.integers(2**63))
        f = opt.faults
        down = ()
        if f.disconnect_at_s is not None:
            down = ((f.disconnect_at_s, f.disconnect_at_s + f.disconnect_for_s),)
        net = LinkParams(
            delay_s=sc.net_delay_s + f.extra_delay_s,
            jitter_s=sc.net_jitter_s,
            loss=f.loss,
            duplicate=f.duplicate,
            reorder=f.reorder,
            in_order=f.reorder == 0.0,
            down_intervals_s=down,
            drift_s=sc.net_drift_s,
            drift_period_s=sc.net_drift_period_s,
            drift_phase_rad=float(rng_display.uniform(0, 2 * math.pi)),
        )
        # The way back has its own delay and drift: clock sync is biased by the difference.
        net_up = replace(
            net,
            delay_s=sc.net_delay_up_s + f.extra_delay_s,
            drift_phase_rad=float(rng_display.uniform(0, 2 * math.pi)),
        )
        self.history = DisplayHistory(self.screen)
        timings = StationTimings(retransmit_timeout_s=0.15, ping_interval_s=0.5)
        # The same display-policy core as the aiohttp hub, driven over the virtual links.
        self.displays = VirtualDisplayHub(
            self.clock,
            self._on_display_report,
            timings=timings,
            after_flush=self._after_station_flush,
        )
        self.to_display = Link(self.clock, self._deliver_to_display, net, rng_net)
        self.to_station = Link(self.clock, self._deliver_to_station, net_up, rng_net)
        self.port = self.displays.open_port("sim-station", self.to_display.send)
        offset = sc.display_clock_offset_s
        self.display = VirtualDisplay(
            self.clock,
            self.screen,
            self.history,
            self.to_station.send,
            refresh_hz=sc.display_refresh_hz,
            presentation_delay_s=sc.presentation_delay_s,
            clock_offset_s=offset,
            vsync_phase_s=float(root.uniform(0, 1.0 / max(sc.display_refresh_hz, 1.0))),
            never_ack_displayed=f.never_ack,
            clock_drift_ppm=sc.display_clock_drift_ppm,
            clock_step_s=sc.display_clock_step_s,
            clock_step_at_s=sc.display_clock_step_at_s,
            timestamp_error_prob=sc.display_timestamp_error_prob,
            rng=rng_display,
        )
        self._unsent: list = []
        self._disconnected = False
        self.n_disconnects = 0
        self._done = False
        self._acquired = False
        self.never_acquired = False
        self._search_logged = False
        self._search_end_logged = False
        self._t_touchdown_end: float | None = None
        self.n_frames_captured = 0
        self.n_frames_dropped = 0
        #: Descent steps while the display was disconnected (on its last confirmed config).
        self.n_descents_display_down = 0
        self._cam_phase_s = float(root.uniform(0, 1.0 / sc.camera_fps))
        self.telemetry = None
        if self.pipeline.config.attitude == "telemetry":
            self.telemetry = AutopilotTelemetry(opt.telemetry, seed=sc.seed)

    # --- network plumbing -------------------------------------------------

    def _deliver_to_display(self, text: str) -> None:
        self.display.receive(text)

    @property
    def session(self) -> StationSession:
        """The station's session with the (controlling) virtual display."""
        return self.port.session

    def _deliver_to_station(self, text: str) -> None:
        if self._disconnected:
            return
        self.port.receive(text)

    def _on_display_report(self, ev) -> None:
        """What the display policy reports: the controlling display's events, its loss."""
        now = self.clock.now_s
        if isinstance(ev, DisplayConnected):
            self.log.write("display_connected", now, display_id=ev.display_id)
        elif isinstance(ev, DisplayDisconnected):
            self.log.write("display_disconnected", now, display_id=ev.display_id)
        elif isinstance(ev, ShowDisplayed):
            tb_true = self._true_presented_s(ev.config_id)
            self.recorder.on_displayed(ev, tb_true)
        elif isinstance(ev, (ErrorReceived, ProtocolViolation, ShowRejected)):
            self.log.write("display_error", now, event=type(ev).__name__, **_fields(ev))
        elif isinstance(ev, (ShowNotShown, AckRefused, ChangeUnconfirmed)):
            self.log.write("display_policy", now, event=type(ev).__name__, **_fields(ev))
        self.pipeline.on_display_event(ev)
        self.video_timing.on_display_event(ev)

    def _after_station_flush(self, port) -> None:
        # The first config once the display is admitted; shows held while it was away.
        if port is not self.port or not self.port.session.is_open:
            return
        now = self.clock.now_s
        if not self.pipeline.started:
            self._send_shows(self.pipeline.start(now))
        if self._unsent:
            pending, self._unsent = self._unsent, []
            self._send_shows(pending)

    def _send_shows(self, cmds) -> None:
        now = self.clock.now_s
        for cmd in cmds:
            if self._disconnected or not self.port.session.is_open:
                self._unsent.append(cmd)
                continue
            seq = self.displays.show(cmd.config_id, cmd.displayed_spec)
            if seq is None:
                continue  # the policy refused it (ShowNotShown is reported and logged)
            self.pipeline.on_show_sent(cmd, seq, now)
            self.recorder.on_sent(cmd, seq, now)

    def _true_presented_s(self, config_id: int) -> float | None:
        return self.history.last_presented_s(config_id)

    # --- physics and camera -----------------------------------------------

    def _physics(self) -> None:
        dt = 1.0 / self.options.physics_hz
        self.vehicle.step(dt)
        if self.telemetry is not None:
            self._telemetry_tick()
        v = self.vehicle
        if v.touchdown_t_s is not None and self._t_touchdown_end is None:
            self._t_touchdown_end = v.touchdown_t_s + self.options.after_touchdown_s
            v.disarm()
        if self._t_touchdown_end is not None and self.clock.now_s >= self._t_touchdown_end:
            self._done = True
            return
        self.clock.call_later(dt, self._physics)

    def _telemetry_tick(self) -> None:
        """The autopilot's messages of this step, and the station's TIMESYNC requests."""
        now = self.clock.now_s
        msgs = self.telemetry.on_physics(now, self.vehicle)
        if self.pipeline.attitude.clock.timesync_due(now):
            msgs += self.telemetry.timesync_request(now, now)
        for m in msgs:
            self.clock.call_at(
                m.t_arrival_s,
                lambda m=m: deliver_telemetry(
                    self.pipeline.attitude, m, self.clock.now_s, self.pipeline.height
                ),
            )

    def _capture(self) -> None:
        sc, f = self.scenario, self.options.faults
        t = self.clock.now_s
        self.clock.call_later(1.0 / sc.camera_fps, self._capture)
        if self.vehicle.landed:
            return
        self.n_frames_captured += 1
        frozen = f.video_freeze_at_s is not None and (
            f.video_freeze_at_s <= t < f.video_freeze_at_s + f.video_freeze_for_s
        )
        if frozen or (f.frame_drop and self._rng_video.random() < f.frame_drop):
            self.n_frames_dropped += 1
            return
        t_arrive = self.video_link.arrival_s(t)
        if t_arrive is None:
            self.n_frames_dropped += 1  # lost on the video link
            return
        T_world_cam = self.vehicle.T_world_cam
        T_cam_marker_true = self.rig.T_cam_marker(T_world_cam)
        shown = self.history.at(t)
        v_cam = self.vehicle.velocity_cam_mps()
        w_cam = self.vehicle.angular_velocity_cam_radps()
        # The frame's readout ends now; it saw the screen over its whole window.
        exposed = self.rig.expose(T_world_cam, self.history, t, v_cam, w_cam)
        image = exposed.image
        if f.camera_blind_at_s is not None and (
            f.camera_blind_at_s <= t < f.camera_blind_at_s + f.camera_blind_for_s
        ):
            image = np.full_like(image, 128)  # blinded: the frame arrives, showing nothing
        truth = {
            "configs_in_frame": exposed.config_ids,
            "t_capture_true_s": t,
            "T_cam_marker_true": T_cam_marker_true,
            "p_world_m": self.vehicle.state.p_world_m - self.T_world_marker[:3, 3],
            "config_on_screen": shown.config_id,
            "family_on_screen": None if shown.config_id is None else shown.spec.kind,
            "latency_true_s": sc.video_latency_s,
        }
        frame = CameraFrame(image, t_arrive)
        t_ready = t_arrive + sc.pose_compute_s
        self.clock.call_at(t_ready, lambda: self._process(frame, truth))

    def _process(self, frame: CameraFrame, truth: dict) -> None:
        sc = self.scenario
        now = self.clock.now_s
        # The station sees the observation only; the truth goes to the scorer.
        res, stamp = self._stamp_and_process(frame, now)
        self._send_shows(res.shows)
        self.recorder.on_frame(
            res,
            image=frame.image if self.recorder.video is not None else None,
            latency_est_s=stamp.latency_s,
            T_world_marker=self.T_world_marker,
            T_body_cam=self.vehicle.params.T_body_cam,
            **truth,
        )
        if self._disconnected and res.descending:
            self.n_descents_display_down += 1
        if res.config_id is not None or res.beacon_flown:
            self._acquired = True
        timeout = self.options.acquire_timeout_s
        search = self.pipeline.pilot.search
        if self._note_search(now):
            self._done = True  # the attempt is given up: the operator takes over
        if search is not None:
            timeout = None  # the search and its policy decide when to give up
        if not self._acquired and timeout is not None and now > timeout:
            self._done = True
            self.never_acquired = True
        cmd = VelocityCommand(tuple(float(v) for v in res.v_body_mps), float(res.yaw_rate_radps))
        if res.land:
            self.clock.call_at(now + sc.command_latency_s, self.vehicle.land)
        else:
            self.clock.call_at(now + sc.command_latency_s, lambda: self.vehicle.command(cmd))

    def _disconnect(self) -> None:
        """The display's socket closes: both sessions end (links are down meanwhile)."""
        self._disconnected = True
        self.n_disconnects += 1
        self.log.write("fault", self.clock.now_s, fault="display_disconnect")
        self.displays.close_port(self.port)  # the policy reports the display down

    def _reconnect(self) -> None:
        """The display connects again: a new session on each side, a new hello."""
        self._disconnected = False
        self.log.write("fault", self.clock.now_s, fault="display_reconnect")
        self.port = self.displays.open_port(
            f"sim-station-{self.n_disconnects + 1}", self.to_display.send
        )
        self.display.reconnect()

    def _clock_jump(self) -> None:
        self.display.jump_clock(self.options.faults.clock_jump_s)
        jump_s = self.options.faults.clock_jump_s
        self.log.write("fault", self.clock.now_s, fault="display_clock_jump", jump_s=jump_s)

    # --- run ----------------------------------------------------------------

    def run(self) -> SimResult:
        wall0 = time.perf_counter()
        sc = self.scenario
        self.clock.call_at(0.0, self._physics)
        self.clock.call_at(self._cam_phase_s, self._capture)
        f = self.options.faults
        if f.clock_jump_at_s is not None:
            self.clock.call_at(f.clock_jump_at_s, self._clock_jump)
        if f.disconnect_at_s is not None:
            self.clock.call_at(f.disconnect_at_s, self._disconnect)
            self.clock.call_at(f.disconnect_at_s + f.disconnect_for_s, self._reconnect)
        self.display.flush()
        self.clock.run_until(sc.max_time_s, stop=lambda: self._done)
        wall = time.perf_counter() - wall0
        t_end = self.clock.now_s
        extra = {
            "mode": "fast",
            "scenario": sc.name,
            "seed": sc.seed,
            "strategy": self.options.pipeline.strategy,
            "timing": self.options.pipeline.timing,
            "id_banks": self.options.pipeline.id_banks,
            "camera": sc.camera,
            "screen": sc.screen,
            "switch_distance_m": round(self.pipeline.controller.switch_distance_m, 3),
            "frames_dropped": self.n_frames_dropped,
            "video_stalls": len(self.video_link.stalls),
            "video_spikes": self.video_link.n_spikes,
            "display_timestamp_errors": self.display.n_timestamp_errors,
            "calibration_error": sc.calibration_error,
            "video_latency_est_ms": round(1000 * self.video_timing.latency_s, 2),
            "timeline_margin_ms": round(1000 * self.pipeline.margin_s, 2),
            "descents_while_display_down": self.n_descents_display_down,
            "never_acquired": self.never_acquired or not self._acquired,
            **self._station_extra(),
            "retransmits": self.session.n_retransmits,
            "messages_dropped": self.to_display.stats.dropped + self.to_station.stats.dropped,
            "display_connections": self.display.n_connections,
            "max_tilt_deg": round(self.vehicle.max_tilt_deg, 2),
            "attitude": self.pipeline.config.attitude,
            "attitude_fallback_frames": self.pipeline.n_attitude_fallbacks,
            "wall_s": round(wall, 3),
            "speedup_vs_realtime": round(t_end / wall, 2) if wall > 0 else None,
        }
        T_cam_marker_final = self.rig.T_cam_marker(self.vehicle.T_world_cam)
        summary = self.recorder.finish(
            self.vehicle, self.T_world_marker, t_end, extra, T_cam_marker_final
        )
        self.log.write_summary(summary)
        self.log.close()
        return SimResult(summary, self.recorder.metrics, self.log, wall)


def _fields(ev) -> dict:
    """An event's fields for a log line (its own ``t_s`` is the line's time already)."""
    return {k: v for k, v in vars(ev).items() if k != "t_s"}


def run_fast(scenario: Scenario, options: SimOptions | None = None) -> SimResult:
    return FastSim(scenario, options).run()
