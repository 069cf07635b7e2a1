"""The simulated world around the station: what was on screen, and what the camera saw.

* ``DisplayHistory`` — per display, every (t_presented, config, framebuffer)
  in station time, so a frame captured at t sees what was on screen at t
  (the camera must never see the future, nor the past).
* ``CameraRig`` — turns the vehicle's camera pose and the framebuffer on
  screen into the grey image the station receives: ``SyntheticCamera`` for
  the optics and sensor, then the video link's JPEG compression.
* ``VirtualDisplay`` — the fast mode's display: the real ``DisplaySession``
  fed over a ``virtual_net.Link``, presenting at its refresh ticks plus a
  presentation delay, acking with its own clock — offset, drifting (ppm) and
  stepped once — and, on some frames, reporting the presentation one refresh
  early or late as browsers' frame timestamps do. ``DisplayHistory`` keeps the
  *true* presentation instants: it is the camera's view and the scorer's truth.
* ``SessionTimer`` — drives a sans-I/O session's ``get_timer``/``handle_timer``
  on the virtual clock.

Frames: world (screen centre, z up), marker (= screen: x right, y down, z
into the screen), camera (OpenCV); see ``dynmarker.sim.vehicle``.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dynmarker.geometry.camera import CameraModel
from dynmarker.geometry.transforms import inv_T
from dynmarker.markers.beacon import chips_between, state_of_chip
from dynmarker.markers.render import render, render_beacon
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Beacon, Blank, MarkerSpec
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ShowRequested
from dynmarker.sim.scenarios import ImageLink
from dynmarker.sim.virtual_clock import EventHandle, VirtualClock

# --- what was on screen -------------------------------------------------


@dataclass(frozen=True)
class DisplayFrame:
    """One presented frame: on screen from ``t_presented_s`` (station time) on."""

    t_presented_s: float
    config_id: int | None  # None: the blank screen before the first show
    spec: MarkerSpec
    framebuffer: np.ndarray  # uint8 (H, W)


# Renders shared by every landing in this process (a bench worker flies
# hundreds with the same few configs): read-only arrays, so sharing is safe,
# and the same array each time lets the synthetic camera keep its pyramids.
_SHARED_RENDERS: dict[tuple[str, str], np.ndarray] = {}
_SHARED_RENDERS_MAX = 32


def _shared_render(spec: MarkerSpec, spec_key: str, screen: ScreenGeometry) -> np.ndarray:
    key = (screen.model_dump_json(), spec_key)
    fb = _SHARED_RENDERS.pop(key, None)
    if fb is None:
        fb = render(spec, screen)
        fb.setflags(write=False)
    _SHARED_RENDERS[key] = fb  # most recently used last
    while len(_SHARED_RENDERS) > _SHARED_RENDERS_MAX:
        del _SHARED_RENDERS[next(iter(_SHARED_RENDERS))]
    return fb


class FramebufferCache:
    """Renders each spec once: a landing shows a few dozen configs, many times each."""

    def __init__(self, screen: ScreenGeometry, max_entries: int = 64) -> None:
        self.screen = screen
        self._cache: dict[str, np.ndarray] = {}
        self._max = max_entries

    def get_beacon(self, spec: Beacon, dark: bool) -> np.ndarray:
        """One state of a beacon's framebuffer, rendered once."""
        key = spec.model_dump_json() + ("#dark" if dark else "#light")
        fb = self._cache.get(key)
        if fb is None:
            fb = render_beacon(spec, self.screen, dark)
            fb.setflags(write=False)
            self._cache[key] = fb
        return fb

    def get(self, spec: MarkerSpec) -> np.ndarray:
        key = spec.model_dump_json()
        fb = self._cache.get(key)
        if fb is None:
            fb = _shared_render(spec, key, self.screen)
            if len(self._cache) >= self._max:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = fb
        return fb


class DisplayHistory:
    """Frames a display presented, in station time; ``at(t)`` is what was on screen at t."""

    def __init__(self, screen: ScreenGeometry, keep_s: float = 10.0) -> None:
        self.screen = screen
        self.cache = FramebufferCache(screen)
        blank = Blank()
        self._frames: list[DisplayFrame] = [
            DisplayFrame(-math.inf, None, blank, self.cache.get(blank))
        ]
        self._times: list[float] = [-math.inf]
        self._keep_s = keep_s
        self.n_presented = 0
        #: The display's refresh rate: a beacon flips on its refreshes (VirtualDisplay sets it).
        self.refresh_hz = 60.0

    def add(self, t_presented_s: float, config_id: int | None, spec: MarkerSpec) -> DisplayFrame:
        if t_presented_s < self._times[-1]:
            # Presentation times of one display only go forward; keep order anyway.
            t_presented_s = self._times[-1]
        frame = DisplayFrame(t_presented_s, config_id, spec, self.cache.get(spec))
        self._frames.append(frame)
        self._times.append(t_presented_s)
        self.n_presented += 1
        # Forget frames long gone, but always keep the one on screen.
        while len(self._times) > 2 and self._times[1] < t_presented_s - self._keep_s:
            del self._frames[0], self._times[0]
        return frame

    def at(self, t_s: float) -> DisplayFrame:
        i = bisect_right(self._times, t_s) - 1
        frame = self._frames[max(i, 0)]
        if isinstance(frame.spec, Beacon):  # the state it shows at t_s
            return self._beacon_states(frame, t_s, t_s)[0][2]
        return frame

    def frames_between(self, t0_s: float, t1_s: float) -> list[tuple[float, float, DisplayFrame]]:
        """The frames on screen at some instant of [t0_s, t1_s], oldest first.

        Each as (t_from_s, t_to_s, frame): the part of the window it was on
        screen (clipped to the window). What a camera exposing over the window
        integrates; ``[at(t)]`` when nothing changed.
        """
        if not t1_s >= t0_s:
            raise ValueError(f"need t0_s <= t1_s, got {t0_s}, {t1_s}")
        i0 = max(bisect_right(self._times, t0_s) - 1, 0)
        i1 = max(bisect_right(self._times, t1_s) - 1, 0)
        out = []
        for i in range(i0, i1 + 1):
            end = self._times[i + 1] if i + 1 < len(self._times) else math.inf
            a, b = max(self._times[i], t0_s), min(end, t1_s)
            if b > a or (t0_s == t1_s and i == i1):
                if isinstance(self._frames[i].spec, Beacon):
                    out.extend(self._beacon_states(self._frames[i], a, b))
                else:
                    out.append((a, b, self._frames[i]))
        return out

    def _beacon_states(
        self, frame: DisplayFrame, a: float, b: float
    ) -> list[tuple[float, float, DisplayFrame]]:
        """A beacon's part [a, b] split at the refreshes where it changes state, each
        part with that state's framebuffer: the camera sees the true blinking."""
        spec = frame.spec
        out = []
        for t_from, t_to, k in chips_between(
            frame.t_presented_s, spec.chip_ms / 1000.0, self.refresh_hz, a, b
        ):
            fb = self.cache.get_beacon(spec, state_of_chip(spec.code, k) > 0)
            out.append((t_from, t_to, DisplayFrame(frame.t_presented_s, frame.config_id, spec, fb)))
        return out

    @property
    def latest(self) -> DisplayFrame:
        return self._frames[-1]

    def last_presented_s(self, config_id: int) -> float | None:
        """When ``config_id`` was last presented (station time, s), if still remembered."""
        for fr in reversed(self._frames):
            if fr.config_id == config_id:
                return fr.t_presented_s
        return None


# --- what the camera saw -------------------------------------------------


@dataclass(frozen=True)
class Exposure:
    """One exposed frame: the image, and (for the scorer only) what it saw and when.

    ``config_ids``: every config on screen during the frame's sensing window,
    oldest first (two for a frame that straddled a display refresh).
    ``t_mid_s``: the middle of the window; ``T_cam_marker_mid``: the true pose then.
    """

    image: np.ndarray
    config_ids: tuple[int | None, ...]
    t_mid_s: float
    T_cam_marker_mid: np.ndarray
    exposure_s: float
    gain: float


class CameraRig:
    """The downward camera and its video link: pose + what was on screen -> uint8 (h, w) image.

    ``SyntheticCamera`` does the optics and sensor (area-sampled warp, blur,
    noise, gamma, rolling shutter, per-pixel motion blur); the rig adds what
    lives around it (``link.sensor``): auto-exposure between frames, a cloud
    changing the ambient light, the sun's glare on the screen glass where the
    geometry puts it, and the link's JPEG compression last, as on a WiFi or
    USB (MJPEG) video link.

    Time: the pose handed in is the camera's at the *end* of the frame's
    readout (the last row's exposure end); the frame's sensing window is the
    readout plus the exposure before it.
    """

    def __init__(
        self,
        camera: CameraModel,
        screen: ScreenGeometry,
        T_world_marker: np.ndarray,
        link: ImageLink,
        seed: int = 0,
    ) -> None:
        from dynmarker.sim.auto_exposure import AutoExposure
        from dynmarker.sim.synthetic_camera import SyntheticCamera

        self.camera = camera
        self.screen = screen
        self.T_world_marker = np.asarray(T_world_marker, dtype=np.float64)
        self.link = link
        self.sensor = link.sensor
        self._rng = np.random.default_rng([seed, 0xCA])
        self.synthetic = SyntheticCamera(
            camera,
            screen,
            blur_sigma_px=link.blur_sigma_px,
            read_noise=link.read_noise,
            shot_noise=link.shot_noise,
            ground_texture_seed=seed % 7,
            seed=seed,
        )
        s = self.sensor
        world_rng = np.random.default_rng([seed, 0x5C3E])
        # The true readout: the declared one within its tolerance.
        self.readout_s = s.readout_s * (1.0 + s.readout_tolerance * world_rng.uniform(-1, 1))
        self.t_cloud_s = float(world_rng.uniform(*s.cloud_window_s))
        el = math.radians(float(world_rng.uniform(*s.sun_elevation_deg)))
        az = float(world_rng.uniform(0.0, 2.0 * math.pi))
        sun_down_world = -np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        self._sun_down_marker = self.T_world_marker[:3, :3].T @ sun_down_world
        self._ae = AutoExposure(s, link.exposure_s) if s.auto_exposure else None
        #: The camera streamed before the run began: its auto-exposure has settled on
        #: the first view (done at the first frame, whose pose only then is known).
        self._ae_settled = False

    def _settle_exposure(self, T_cam_marker: np.ndarray, scene: dict, steps: int = 4) -> None:
        """Bring the auto-exposure to where it settles for this view (a few noiseless
        renders, no random draws): a run starts with a camera that has been streaming,
        not one that was just switched on. Hunting after a change of light stays."""
        for _ in range(steps):
            t_exp, gain = self._exposure()
            image = self.synthetic.capture(
                None,
                T_cam_marker,
                exposure_time_s=t_exp,
                exposure=t_exp * gain / self.link.exposure_s,
                noise=False,
                **scene,
            )
            if abs(self._ae.settle_step(image)) < 0.02:
                break

    def T_cam_marker(self, T_world_cam: np.ndarray) -> np.ndarray:
        """Ground truth: the marker (screen) frame in the camera frame, (4, 4)."""
        return inv_T(T_world_cam) @ self.T_world_marker

    def illumination(self, t_s: float | None) -> float:
        """Ambient light at station time ``t_s`` (None: the rig's base illumination)."""
        s = self.sensor
        base = s.illumination
        if t_s is None or not s.cloud:
            return base
        t0, ramp = self.t_cloud_s, max(s.cloud_ramp_s, 1e-6)
        t1 = t0 + s.cloud_duration_s
        if t_s <= t0 or t_s >= t1 + ramp:
            f = 0.0
        elif t_s < t0 + ramp:
            f = (t_s - t0) / ramp
        elif t_s <= t1:
            f = 1.0
        else:
            f = 1.0 - (t_s - t1) / ramp
        return base * (1.0 + f * (s.cloud_illumination - 1.0))

    def glare(self, T_cam_marker: np.ndarray):
        """The sun's specular spot on the screen glass for this camera position, or None."""
        from dynmarker.sim.synthetic_camera import Glare

        s = self.sensor
        if not s.glare or s.glare_strength <= 0:
            return None
        eye = -T_cam_marker[:3, :3].T @ T_cam_marker[:3, 3]  # camera in the marker frame
        sun = self._sun_down_marker
        if sun[2] <= 1e-6 or eye[2] >= 0:
            return None
        # The mirror point p: the sun's ray reflected at p (z flipped) reaches the eye.
        lam = -eye[2] / sun[2]
        p = eye[:2] - lam * sun[:2]
        half_w = self.screen.width_mm / 2000.0 + 3 * s.glare_radius_m
        half_h = self.screen.height_mm / 2000.0 + 3 * s.glare_radius_m
        if abs(p[0]) > half_w or abs(p[1]) > half_h:
            return None
        return Glare((float(p[0]), float(p[1])), s.glare_radius_m, s.glare_strength)

    @property
    def window_s(self) -> float:
        """The true sensing window of the next frame: readout + current exposure, s."""
        return self.readout_s + self._exposure()[0]

    def _exposure(self) -> tuple[float, float]:
        if self._ae is None:
            return self.link.exposure_s, 1.0
        return self._ae.current()

    def expose(
        self,
        T_world_cam: np.ndarray,
        history: DisplayHistory,
        t_end_s: float,
        v_cam_mps: np.ndarray | None = None,
        omega_cam_radps: np.ndarray | None = None,
    ) -> Exposure:
        """The frame whose readout ends at ``t_end_s``, seeing the display's history."""
        t_exp, _ = self._exposure()
        window = self.readout_s + t_exp
        shown = history.frames_between(t_end_s - window, t_end_s)
        t_mid = t_end_s - window / 2.0
        frames = [(a - t_mid, b - t_mid, f.framebuffer) for a, b, f in shown]
        return self._expose(
            T_world_cam,
            frames,
            tuple(f.config_id for _, _, f in shown),
            t_mid - t_end_s,
            t_end_s,
            v_cam_mps,
            omega_cam_radps,
        )

    def capture(
        self,
        T_world_cam: np.ndarray,
        framebuffer: np.ndarray,
        v_cam_mps: np.ndarray | None = None,
        omega_cam_radps: np.ndarray | None = None,
        t_end_s: float | None = None,
    ) -> np.ndarray:
        """The image of one framebuffer (no display history: the screen does not change)."""
        t_exp, _ = self._exposure()
        half = (self.readout_s + t_exp) / 2.0
        frame = self._expose(
            T_world_cam,
            [(-math.inf, math.inf, framebuffer)],
            (None,),
            -half,
            t_end_s,
            v_cam_mps,
            omega_cam_radps,
        )
        return frame.image

    def _expose(self, T_world_cam, frames, config_ids, dt_mid_s, t_end_s, v_cam, w_cam) -> Exposure:
        from dynmarker.sim.synthetic_camera import moved_pose

        T_end = self.T_cam_marker(T_world_cam)
        v = np.zeros(3) if v_cam is None else np.asarray(v_cam, dtype=np.float64)
        w = np.zeros(3) if w_cam is None else np.asarray(w_cam, dtype=np.float64)
        R_mid, t_mid = moved_pose(T_end, v, w, np.array([dt_mid_s]))
        T_mid = np.eye(4)
        T_mid[:3, :3], T_mid[:3, 3] = R_mid[0], t_mid[0]
        t_mid_s = math.nan if t_end_s is None else t_end_s + dt_mid_s
        s = self.sensor
        scene = dict(
            screen_frames=frames,
            velocity_cam_mps=v,
            angular_velocity_cam_radps=w,
            readout_s=self.readout_s,
            glare=self.glare(T_mid),
            illumination=self.illumination(None if t_end_s is None else t_mid_s),
            screen_reflectance=s.screen_reflectance,
            viewing_angle_falloff=s.viewing_angle_falloff,
        )
        if self._ae is not None and not self._ae_settled:
            self._ae_settled = True
            self._settle_exposure(T_mid, scene)
        t_exp, gain = self._exposure()
        image = self.synthetic.capture(
            None,
            T_mid,
            rng=self._rng,
            exposure_time_s=t_exp,
            exposure=t_exp * gain / self.link.exposure_s,
            jpeg_quality=self.link.jpeg_quality,
            **scene,
        )
        if self._ae is not None:
            self._ae.meter(image)
        return Exposure(image, tuple(config_ids), t_mid_s, T_mid, t_exp, gain)


# --- the fast mode's display ----------------------------------------------


class SessionTimer:
    """Keeps one event on the virtual clock at a session's ``get_timer()``.

    ``clock_offset_s`` and ``clock_drift_ppm`` convert the session's clock to
    the virtual (station) clock: session time = station time · (1 + ppm·1e-6)
    + offset.
    """

    def __init__(
        self,
        clock: VirtualClock,
        session,
        after_fire: Callable[[], None],
        clock_offset_s: float = 0.0,
        clock_drift_ppm: float = 0.0,
    ) -> None:
        self.clock = clock
        self.session = session
        self.after_fire = after_fire
        self.offset_s = clock_offset_s
        self.rate = 1.0 + clock_drift_ppm * 1e-6
        self._handle: EventHandle | None = None
        self._t_s: float | None = None

    def to_session_s(self, t_station_s: float) -> float:
        return t_station_s * self.rate + self.offset_s

    def to_station_s(self, t_session_s: float) -> float:
        return (t_session_s - self.offset_s) / self.rate

    def rearm(self) -> None:
        if self.session is None:
            return
        t = self.session.get_timer()
        t_station = None if t is None else self.to_station_s(t)
        if t_station == self._t_s and self._handle is not None:
            return
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None
        self._t_s = t_station
        if t_station is not None:
            self._handle = self.clock.call_at(t_station, self._fire)

    def cancel(self) -> None:
        """Stop driving this session (it was closed)."""
        if self._handle is not None:
            self._handle.cancel()
        self._handle = None
        self._t_s = None
        self.session = None

    def _fire(self) -> None:
        self._handle = None
        self._t_s = None
        self.session.handle_timer(self.to_session_s(self.clock.now_s))
        self.after_fire()
        self.rearm()


class VirtualDisplay:
    """A display in fast mode: real ``DisplaySession``, framebuffer, vsync, own clock.

    ``send`` puts a text on the link towards the station. The display's clock
    is the station's · (1 + ``clock_drift_ppm``·1e-6) plus ``clock_offset_s``;
    it steps by ``clock_step_s`` at ``clock_step_at_s`` (station time) and by
    any injected jump. With probability ``timestamp_error_prob`` a presented
    frame is reported one refresh early or late; the history keeps the truth.
    """

    def __init__(
        self,
        clock: VirtualClock,
        screen: ScreenGeometry,
        history: DisplayHistory,
        send: Callable[[str], None],
        *,
        display_id: str = "sim-display",
        refresh_hz: float = 60.0,
        presentation_delay_s: float = 0.005,
        clock_offset_s: float = 0.0,
        vsync_phase_s: float = 0.0,
        never_ack_displayed: bool = False,
        clock_drift_ppm: float = 0.0,
        clock_step_s: float = 0.0,
        clock_step_at_s: float | None = None,
        timestamp_error_prob: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.clock = clock
        self.screen = screen
        self.history = history
        self.send = send
        self.refresh_hz = refresh_hz
        history.refresh_hz = refresh_hz  # a beacon on this screen flips on these refreshes
        self.presentation_delay_s = presentation_delay_s
        self.clock_offset_s = clock_offset_s
        self.vsync_phase_s = vsync_phase_s
        self.never_ack_displayed = never_ack_displayed
        self.display_id = display_id
        self.clock_drift_ppm = clock_drift_ppm
        self.timestamp_error_prob = timestamp_error_prob
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self.n_timestamp_errors = 0
        self.session = DisplaySession(display_id, screen, self.display_now_s, refresh_hz=refresh_hz)
        self.timer = self._new_timer()
        if clock_step_at_s is not None and clock_step_s:
            clock.call_at(clock_step_at_s, lambda: self.jump_clock(clock_step_s))
        self.n_connections = 1
        self._pending: dict[int, tuple[int, MarkerSpec]] = {}
        self.n_shows = 0
        self.flush()

    def _new_timer(self) -> SessionTimer:
        return SessionTimer(
            self.clock, self.session, self.flush, self.clock_offset_s, self.clock_drift_ppm
        )

    @property
    def display_now_s(self) -> float:
        return self.clock.now_s * (1.0 + self.clock_drift_ppm * 1e-6) + self.clock_offset_s

    def jump_clock(self, delta_s: float) -> None:
        """The display's clock jumps (NTP step, suspend/resume)."""
        self.clock_offset_s += delta_s
        self.timer.offset_s = self.clock_offset_s
        self.timer.rearm()

    def flush(self) -> None:
        for text in self.session.texts_to_send():
            self.send(text)
        for ev in self.session.events_received():
            if isinstance(ev, ShowRequested):
                self._on_show(ev)
        self.timer.rearm()

    def receive(self, text: str) -> None:
        self.session.receive_text(text, self.display_now_s)
        self.flush()

    def _next_present_s(self) -> float:
        now = self.clock.now_s
        if self.refresh_hz <= 0:
            return now + self.presentation_delay_s
        period = 1.0 / self.refresh_hz
        k = math.floor((now - self.vsync_phase_s) / period) + 1
        return self.vsync_phase_s + k * period + self.presentation_delay_s

    def reconnect(self) -> None:
        """The connection was lost and is made again: a new session, a new hello.

        The screen keeps showing what it showed; shows of the old session that
        were still waiting for their vsync are presented but acked to nobody.
        """
        self.timer.cancel()
        self.session = DisplaySession(
            self.display_id, self.screen, self.display_now_s, refresh_hz=self.refresh_hz
        )
        self.timer = self._new_timer()
        self.n_connections += 1
        self.flush()

    def _on_show(self, ev: ShowRequested) -> None:
        self.n_shows += 1
        # Rendering happens before the next vsync (the agent renders at once).
        self.history.cache.get(ev.spec)
        session = self.session
        self.clock.call_at(self._next_present_s(), lambda: self._present(ev, session))

    def _present(self, ev: ShowRequested, session: DisplaySession) -> None:
        # Shows reach here in seq order (the session drops stale ones), so the
        # newest request is always the last presented.
        self.history.add(self.clock.now_s, ev.config_id, ev.spec)
        t_report = self.display_now_s
        if self.timestamp_error_prob and self.refresh_hz > 0:
            # Drawn for every frame, so the draws do not depend on the acks sent.
            u, side = self._rng.random(), self._rng.random()
            if u < self.timestamp_error_prob:
                self.n_timestamp_errors += 1
                t_report += (1.0 if side < 0.5 else -1.0) / self.refresh_hz
        if not self.never_ack_displayed and session is self.session:
            session.presented(ev.seq, t_report)
        self.flush()
