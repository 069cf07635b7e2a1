"""Scenarios: the rig (camera, screen, delays, noise) and where a landing starts.

``default``: the demo — a 640×480 camera, a 13.3" laptop screen, a 100 ms
video link with jitter, starting ≈ 2.5 m above and 0.5 m off the marker with
a 30° yaw offset.

``paper``: the paper's rig as closely as its text allows (section IV): a
low-cost 320×240 downward camera whose video reaches the station over WiFi
(blur, JPEG compression, ~100 ms latency with jitter), a 13.1" OLED laptop
screen whose largest marker is 15 cm, tracking at 2.5 m.

``sample(seed)`` draws one Monte Carlo instance: start offset and yaw, wind,
latencies and noise seeds vary; the rig stays.

Everything here is world truth (issue 12): the video link's latency, jitter,
spikes, stalls and drops, the network's asymmetric drifting delays, the
display's clock offset, drift and step and its timestamp errors, and how far
the station's calibration is from the real lens. The station is given none
of it; it estimates what it needs (see ``dynmarker.station.video_timing``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from dynmarker.sim.vehicle import VehicleParams, WindParams
from dynmarker.sim.video_link import VideoLinkParams

#: How good the station's calibration is: "careful" (a checkerboard session done
#: well), "bad" (a rushed one, or a lens refocused since), "none" (perfect).
CALIBRATION_ERRORS = ("careful", "bad", "none")


@dataclass(frozen=True)
class ImageLink:
    """What the camera and its video link do to a frame."""

    blur_sigma_px: float = 0.6  # optics + defocus
    read_noise: float = 0.006  # linear radiance sigma (see SyntheticCamera)
    shot_noise: float = 0.03
    jpeg_quality: int | None = None  # None: no compression
    exposure_s: float = 0.008


@dataclass(frozen=True)
class Scenario:
    name: str
    camera: str = "640x480"
    screen: str = "laptop"
    camera_fps: float = 30.0
    image: ImageLink = field(default_factory=ImageLink)
    video_latency_s: float = 0.100
    video_jitter_s: float = 0.010  # scale of the half-normal everyday jitter (not clipped)
    video_spike_prob: float = 0.02  # per frame: 3-5 x video_jitter_s more
    video_stall_rate_hz: float = 0.08  # WiFi stalls of 100-300 ms, then a burst
    video_drop_prob: float = 0.01
    command_latency_s: float = 0.020
    display_refresh_hz: float = 60.0
    presentation_delay_s: float = 0.005  # compositor: vsync to light
    net_delay_s: float = 0.002  # station -> display, one way (fast mode)
    net_delay_up_s: float = 0.004  # display -> station: links are not symmetric
    net_jitter_s: float = 0.001
    #: Both link delays wander by up to this much (a slow sine, per-direction phase).
    net_drift_s: float = 0.002
    net_drift_period_s: float = 20.0
    display_clock_offset_s: float = 0.0  # display clock minus station clock (fast mode)
    display_clock_drift_ppm: float = 30.0  # the display's crystal against the station's
    #: The display's clock steps once (NTP) by this much at this flight time (None: never).
    display_clock_step_s: float = 0.030
    display_clock_step_at_s: float | None = 12.0
    #: Per presented frame: the display reports it one refresh early or late
    #: (browsers' requestAnimationFrame timestamps do this).
    display_timestamp_error_prob: float = 0.05
    #: How far the station's camera model is from the real lens (CALIBRATION_ERRORS).
    calibration_error: str = "careful"
    pose_compute_s: float = 0.005  # modelled perception time in fast mode
    hover_height_m: float = 2.5
    start_height_m: float = 2.5
    start_offset_m: float = 0.5
    start_yaw_deg: float = 30.0
    wind: WindParams = field(default_factory=lambda: WindParams(gust_std_mps=0.05))
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    #: Largest marker the display may show, mm (None: the screen decides).
    max_marker_mm: float | None = None
    max_time_s: float = 60.0
    seed: int = 0
    start_bearing_rad: float = 0.3  # direction of the start offset in the world xy plane

    def __post_init__(self) -> None:
        if self.calibration_error not in CALIBRATION_ERRORS:
            raise ValueError(
                f"calibration_error must be one of {', '.join(CALIBRATION_ERRORS)}, "
                f"got {self.calibration_error!r}"
            )

    def with_overrides(self, **kw) -> Scenario:
        return replace(self, **kw)

    @property
    def video_link(self) -> VideoLinkParams:
        """The camera-to-station link's timing (world truth)."""
        return VideoLinkParams(
            latency_s=self.video_latency_s,
            jitter_s=self.video_jitter_s,
            spike_prob=self.video_spike_prob,
            stall_rate_hz=self.video_stall_rate_hz,
            drop_prob=self.video_drop_prob,
        )

    @property
    def start_p_world_m(self) -> np.ndarray:
        b = self.start_bearing_rad
        return np.array(
            [
                self.start_offset_m * math.cos(b),
                self.start_offset_m * math.sin(b),
                self.start_height_m,
            ]
        )

    @property
    def start_yaw_rad(self) -> float:
        return math.radians(self.start_yaw_deg)

    def sample(self, seed: int) -> Scenario:
        """A Monte Carlo instance of this rig for ``seed`` (deterministic)."""
        rng = np.random.default_rng([seed, 0x5EED])
        offset = float(rng.uniform(0.2, 1.0)) * (self.start_offset_m / 0.5)
        yaw_deg = float(rng.uniform(-45.0, 45.0))
        gust = float(rng.uniform(0.0, 2.0)) * max(self.wind.gust_std_mps, 0.03)
        mean_dir = float(rng.uniform(0, 2 * math.pi))
        mean_speed = float(rng.uniform(0.0, 0.1))
        lat = self.video_latency_s * float(rng.uniform(0.8, 1.3))
        # Drawn after the older draws, so those keep their per-seed values.
        jitter = self.video_jitter_s * float(rng.uniform(0.6, 1.6))
        net_down = self.net_delay_s * float(rng.uniform(0.5, 2.0))
        net_up = self.net_delay_up_s * float(rng.uniform(0.5, 2.0))
        drift_ppm = float(rng.uniform(-50.0, 50.0))
        step_s = float(rng.choice([-1.0, 1.0])) * float(rng.uniform(0.005, 0.080))
        step_at_s = float(rng.uniform(3.0, 25.0))
        return replace(
            self,
            seed=seed,
            start_offset_m=offset,
            start_bearing_rad=float(rng.uniform(0, 2 * math.pi)),
            start_yaw_deg=yaw_deg,
            start_height_m=self.start_height_m + float(rng.uniform(-0.1, 0.2)),
            wind=replace(
                self.wind,
                gust_std_mps=gust,
                mean_mps=(mean_speed * math.cos(mean_dir), mean_speed * math.sin(mean_dir), 0.0),
            ),
            video_latency_s=lat,
            video_jitter_s=jitter,
            net_delay_s=net_down,
            net_delay_up_s=net_up,
            display_clock_drift_ppm=drift_ppm,
            display_clock_step_s=step_s,
            display_clock_step_at_s=step_at_s,
            command_latency_s=self.command_latency_s * float(rng.uniform(0.5, 1.5)),
            display_clock_offset_s=float(rng.uniform(-5.0, 5.0)),
            image=replace(
                self.image,
                read_noise=self.image.read_noise * float(rng.uniform(0.5, 1.5)),
                shot_noise=self.image.shot_noise * float(rng.uniform(0.5, 1.5)),
            ),
        )


SCENARIOS: dict[str, Scenario] = {
    "default": Scenario(name="default"),
    "paper": Scenario(
        name="paper",
        camera="320x240",
        screen="paper-13.1",
        camera_fps=30.0,
        # A cheap analogue-ish WiFi camera: soft optics, visible noise, strong JPEG.
        image=ImageLink(
            blur_sigma_px=0.7, read_noise=0.010, shot_noise=0.045, jpeg_quality=50, exposure_s=0.012
        ),
        video_latency_s=0.120,
        video_jitter_s=0.020,
        command_latency_s=0.040,  # AR.Drone commands also went over WiFi
        max_marker_mm=150.0,
        start_height_m=2.5,
        hover_height_m=2.5,
        start_offset_m=0.4,
        start_yaw_deg=30.0,
        wind=WindParams(gust_std_mps=0.05),
        max_time_s=80.0,
    ),
}


def scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}") from None
