"""What a simulated camera's sensor and surroundings do beyond the optics: the realism knobs.

``SensorSettings`` is part of a rig (``ImageLink.sensor``): rolling-shutter
readout, auto-exposure, the light around the screen (illumination changes,
the sun's glare on the glass, reflections) and the display's viewing-angle
contrast. ``SensorSettings.clean()`` switches all of it off (the ``clean``
scenario, for comparisons with the idealised camera of earlier versions).

Which values a *station* may know: ``readout_s`` and ``exposure_max_s`` are
the camera's declared settings (a real station sets them over V4L2 or reads
them from the datasheet), so the pipeline gets them as configuration. The
true readout of a rig differs from the declared one by up to
``readout_tolerance`` (per seed), and the exposure the auto-exposure picks is
only bounded by ``exposure_max_s``: neither true value reaches the station.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SensorSettings:
    """Sensor and scene realism of one rig (times in seconds, radiance linear in [0, 1])."""

    #: Rolling shutter: time from the first row's exposure start to the last row's (declared).
    readout_s: float = 0.018
    #: The true readout differs from ``readout_s`` by up to this fraction (per seed).
    readout_tolerance: float = 0.05
    #: Auto-exposure: on, its longest exposure time (declared) and largest analogue gain.
    auto_exposure: bool = True
    exposure_max_s: float = 0.012
    exposure_min_s: float = 0.0005
    gain_max: float = 4.0
    #: AE target: mean grey of the metered (centre-weighted) image, 0..255.
    ae_target_grey: float = 110.0
    #: AE loop: the fraction of the log error corrected per frame, and the frames
    #: between a measurement and the frame it changes (sensor pipeline delay).
    #: The loop ignores its delay: at 0.4 with 2 frames it overshoots and hunts
    #: (complex poles at |z| = 0.88) for about a second before it settles; above
    #: about 0.6 it would oscillate for ever.
    ae_gain: float = 0.4
    ae_delay_frames: int = 2
    #: Ambient light on the ground, relative (the screen emits its own light).
    illumination: float = 1.0
    #: A cloud: from a per-seed time in the landing the ambient light drops to
    #: ``cloud_illumination`` (ramp ``cloud_ramp_s``) for ``cloud_duration_s``.
    cloud: bool = True
    cloud_illumination: float = 0.45
    cloud_ramp_s: float = 0.4
    cloud_duration_s: float = 4.0
    cloud_window_s: tuple[float, float] = (2.0, 14.0)
    #: Ambient light the screen glass reflects, as radiance per unit illumination.
    screen_reflectance: float = 0.02
    #: The sun's specular glare on the glass: sun elevation range (deg, per
    #: seed), Gaussian spread on the screen (m) and peak radiance.
    glare: bool = True
    sun_elevation_deg: tuple[float, float] = (55.0, 85.0)
    glare_radius_m: float = 0.025
    glare_strength: float = 0.6
    #: Viewing-angle contrast loss: contrast scales with cos(angle) ** falloff.
    viewing_angle_falloff: float = 1.0

    def __post_init__(self) -> None:
        checks = (
            ("readout_s", self.readout_s >= 0),
            ("readout_tolerance", 0 <= self.readout_tolerance < 0.5),
            ("exposure_max_s", self.exposure_max_s >= self.exposure_min_s > 0),
            ("gain_max", self.gain_max >= 1.0),
            ("ae_target_grey", 0 < self.ae_target_grey < 255),
            ("ae_gain", 0 < self.ae_gain <= 1.0),
            ("ae_delay_frames", self.ae_delay_frames >= 0),
            ("illumination", self.illumination > 0),
            ("cloud_illumination", self.cloud_illumination > 0),
            ("screen_reflectance", self.screen_reflectance >= 0),
            ("glare_radius_m", self.glare_radius_m > 0),
            ("viewing_angle_falloff", self.viewing_angle_falloff >= 0),
        )
        bad = [name for name, ok in checks if not ok]
        if bad:
            raise ValueError(f"SensorSettings: invalid {', '.join(bad)}")

    @property
    def window_s(self) -> float:
        """Declared sensing window of one frame: first row's exposure start to last row's end."""
        return self.readout_s * (1.0 + self.readout_tolerance) + self.exposure_max_s

    @staticmethod
    def clean() -> SensorSettings:
        """The idealised camera: global shutter, fixed exposure, no glare, cloud or angle loss."""
        return SensorSettings(
            readout_s=0.0,
            readout_tolerance=0.0,
            auto_exposure=False,
            cloud=False,
            screen_reflectance=0.0,
            glare=False,
            viewing_angle_falloff=0.0,
        )
