"""Acquisition range and false fixes, per marker family, on each rig's realistic camera.

``acquisition_range_m``: for each rig (``default``, ``paper``, ``1280x720`` =
the default rig with the 1280x720 camera) and family (``beacon``, ``whycon``,
``aruco_board``), the farthest distance of a grid at which >= 95 % of trials
give a *correct* fix within 1 s of the first frame; the grid is walked
outwards and stops at the first distance that fails. A trial: the vehicle
hovers at that height above a screen lying on textured ground, anywhere in
the inner half of the view, drifting at up to 0.4 m/s with a +-2 deg attitude
wobble; the frames come from the rig's ``CameraRig`` (rolling shutter, motion
blur, auto-exposure, noise, JPEG, glare, cloud); the display presents the
config at a random vsync phase and (beacon) blinks on its refreshes. The
station's capture-time estimate is off by N(0, 10 ms).

Correct means: beacon, the fix's pixel within ``BEACON_TOL_PX`` of the
projected patch centre (a bearing error of about 0.3 deg on the default
camera) or inside the patch's image (the bearing hits the screen); WhyCon and
ArUco board, the position within 5 % of the distance.
Each family shows the largest marker of its kind the screen holds (the
beacon: the whole screen; WhyCon: the controller's largest ring; the board:
the controller's largest board).

``false_fixes``: per family, fixes given on ``n`` frames of moving textured
ground with no screen in view (the vehicle flies over the ground at 2-6 m,
0.5-1.5 m/s, with the wobble), the detector searching for the family's
config as the station would. Only the simulator is used here: this is a
bench, the detectors themselves import nothing of it.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, replace

import cv2
import numpy as np

from dynmarker.geometry.camera import CameraModel
from dynmarker.geometry.camera import preset as camera_preset
from dynmarker.geometry.transforms import make_T, rot_x, rot_y, rot_z
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.screen_presets import screen_preset
from dynmarker.markers.specs import Beacon
from dynmarker.sim.scenarios import Scenario, scenario
from dynmarker.sim.vehicle import screen_pose
from dynmarker.sim.world import CameraRig, DisplayHistory
from dynmarker.vision.beacon import BeaconDetector, BeaconDetectorConfig, BeaconTiming

FAMILIES = ("beacon", "whycon", "aruco_board")
RIGS = ("default", "paper", "1280x720")
BEACON_TOL_PX = 3.0
POSE_REL_TOL = 0.05
WITHIN_S = 1.0
MIN_RATE = 0.95
#: Grids walked outwards, m.
GRIDS_M = {
    # The beacon's grid starts at 10 m (nearer, the patch spans > 15 px: tests/vision).
    "beacon": (10.0, 15.0, 20.0, 25.0, 30.0, 40.0),
    "whycon": (3.0, 4.0, 4.5, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 14.0, 16.0),
    "aruco_board": (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0),
}
R_WORLD_CAM_DOWN = np.diag([1.0, -1.0, -1.0])  # camera z down, x along world x


def rig_scenario(rig: str) -> Scenario:
    if rig == "1280x720":
        return replace(scenario("default"), camera="1280x720")
    if rig not in RIGS:
        raise ValueError(f"unknown rig {rig!r}; known: {', '.join(RIGS)}")
    return scenario(rig)


def full_screen_beacon(screen: ScreenGeometry) -> Beacon:
    """The beacon as large as the screen (the whole usable screen blinks)."""
    w, h = screen.size_mm
    return Beacon(width_mm=round(w * 0.999, 3), height_mm=round(h * 0.999, 3))


@dataclass
class _Flight:
    """A hover with drift and wobble: camera pose, velocity and rates at a time."""

    p0_world_m: np.ndarray
    v_world_mps: np.ndarray
    yaw_rad: float
    wobble_rad: float
    wobble_hz: float
    phase: float

    def attitude(self, t_s: float) -> tuple[float, float]:
        a = self.wobble_rad * math.sin(2 * math.pi * self.wobble_hz * t_s + self.phase)
        b = self.wobble_rad * math.cos(2 * math.pi * self.wobble_hz * 0.7 * t_s + self.phase)
        return a, b

    def T_world_cam(self, t_s: float) -> np.ndarray:
        roll, pitch = self.attitude(t_s)
        R = rot_z(self.yaw_rad) @ rot_x(roll) @ rot_y(pitch) @ R_WORLD_CAM_DOWN
        return make_T(R, self.p0_world_m + self.v_world_mps * t_s)

    def motion_cam(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        R = self.T_world_cam(t_s)[:3, :3]
        dt = 1e-3
        r0, p0 = self.attitude(t_s)
        r1, p1 = self.attitude(t_s + dt)
        w_world = R @ np.zeros(3) + np.array([(r1 - r0) / dt, (p1 - p0) / dt, 0.0])
        return R.T @ self.v_world_mps, R.T @ w_world


def _flight_over_screen(rng, height_m: float, camera: CameraModel) -> _Flight:
    # The screen anywhere in the inner half of the view.
    hx = math.tan(camera.hfov_rad / 2) * height_m * 0.5
    hy = math.tan(camera.vfov_rad / 2) * height_m * 0.5
    p0 = np.array([rng.uniform(-hx, hx), rng.uniform(-hy, hy), height_m])
    speed = rng.uniform(0.0, 0.4)
    ang = rng.uniform(0, 2 * math.pi)
    v = np.array([speed * math.cos(ang), speed * math.sin(ang), 0.0])
    p0 = p0 - v * 0.5  # centred on the second's middle
    return _Flight(
        p0,
        v,
        rng.uniform(-math.pi, math.pi),
        math.radians(2.0),
        rng.uniform(0.3, 1.0),
        rng.uniform(0, 2 * math.pi),
    )


class _FamilyUnderTest:
    """One family's spec, model and the station's detector for it."""

    def __init__(self, family: str, camera: CameraModel, screen: ScreenGeometry, sc: Scenario):
        from dynmarker.control.marker_controller import MarkerController

        self.family = family
        self.camera = camera
        self.sensor = sc.image.sensor
        ctl = MarkerController(camera, screen)
        if family == "beacon":
            self.spec = full_screen_beacon(screen)
        elif family == "whycon":
            self.spec = ctl._whycon_specs()[0]
        elif family == "aruco_board":
            self.spec = ctl.largest_board_specs()[0]
        else:
            raise ValueError(f"unknown family {family!r}; known: {', '.join(FAMILIES)}")
        # As the station builds it: a ring's model carries the display area around it.
        self.model = (
            self.spec.model_3d(screen.size_mm) if family == "whycon" else self.spec.model_3d()
        )
        self.beacon_config: BeaconDetectorConfig | None = None
        self.whycon_options: dict | None = None
        self.new_detector()

    def new_detector(self) -> None:
        if self.family == "beacon":
            s = self.sensor
            self.det = BeaconDetector(
                self.camera,
                BeaconTiming(readout_s=s.readout_s, exposure_max_s=s.exposure_max_s),
                self.beacon_config,
            )
        elif self.family == "whycon":
            from dynmarker.vision.whycon import WhyConDetector

            self.det = WhyConDetector(self.camera, **(self.whycon_options or {}))
        else:
            from dynmarker.vision.aruco import ArucoBoardDetector

            self.det = ArucoBoardDetector(self.camera)

    def detect(self, image, t_capture_s: float, t_presented_s: float | None):
        """The fix as (kind, value): ('bearing', (u, v)) or ('position', t_cam_marker_m)."""
        if self.family == "beacon":
            fix = self.det.detect(
                image, t_capture_s, t_presented_s, self.spec.code, self.spec.chip_ms / 1000.0
            )
            return None if fix is None else ("bearing", np.array([fix.u_px, fix.v_px]))
        d = self.det.detect(image, {1: self.model}, t_capture_s)
        return None if d is None else ("position", d.t_cam_marker_m)


def _setup(rig: str, family: str):
    sc = rig_scenario(rig)
    camera = camera_preset(sc.camera)
    screen = screen_preset(sc.screen).geometry()
    return sc, camera, screen, _FamilyUnderTest(family, camera, screen, sc)


def trial(rig_sc, camera, screen, fut: _FamilyUnderTest, distance_m: float, seed: int) -> dict:
    """One acquisition attempt: did a correct fix come within 1 s? (and any wrong ones)."""
    rng = np.random.default_rng([seed, int(distance_m * 1000), 0xAC0])
    T_world_marker = screen_pose(yaw_rad=rng.uniform(-math.pi, math.pi))
    rig = CameraRig(camera, screen, T_world_marker, rig_sc.image, seed=seed)
    history = DisplayHistory(screen)
    history.refresh_hz = rig_sc.display_refresh_hz
    t_presented = 1.0 / rig_sc.display_refresh_hz * rng.integers(0, 6)
    history.add(t_presented, 1, fut.spec)
    flight = _flight_over_screen(rng, distance_m, camera)
    fut.new_detector()
    period = 1.0 / rig_sc.camera_fps
    t_end = t_presented + rng.uniform(0.0, period)
    n_wrong = 0
    t_first = None
    while True:
        exp = rig.expose(flight.T_world_cam(t_end), history, t_end, *flight.motion_cam(t_end))
        t_cap = exp.t_mid_s
        if t_first is None:
            t_first = t_cap
        if t_cap - t_first > WITHIN_S:
            return {"ok": False, "wrong": n_wrong}
        # The station's capture-time estimate, off by its measured error.
        t_est = t_cap + rng.normal(0.0, 0.010)
        got = fut.detect(exp.image, t_est, t_presented)
        if got is not None:
            if _correct(got, exp.T_cam_marker_mid, fut, camera):
                out = {"ok": True, "wrong": n_wrong, "t_s": t_cap - t_first}
                if got[0] == "bearing":
                    out["err_px"] = _bearing_err_px(got[1], exp.T_cam_marker_mid, fut, camera)
                return out
            n_wrong += 1
        t_end += period


def _bearing_err_px(uv, T_cam_marker: np.ndarray, fut, camera: CameraModel) -> float:
    centre = T_cam_marker @ np.append(fut.model.center_marker_m, 1.0)
    return float(np.linalg.norm(camera.project_points(centre[None, :3])[0] - uv))


def _correct(got, T_cam_marker: np.ndarray, fut: _FamilyUnderTest, camera: CameraModel) -> bool:
    kind, val = got
    if kind == "bearing":
        centre = T_cam_marker @ np.append(fut.model.center_marker_m, 1.0)
        uv = camera.project_points(centre[None, :3])[0]
        if float(np.linalg.norm(uv - val)) <= BEACON_TOL_PX:
            return True
        # Or the bearing hits the screen itself: the fix lies inside the patch's image.
        w, h = fut.model.width_m / 2, fut.model.height_m / 2
        c = fut.model.center_marker_m
        quad = np.array(
            [
                [c[0] + sx * w, c[1] + sy * h, 0.0, 1.0]
                for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
            ]
        )
        px = camera.project_points((quad @ T_cam_marker.T)[:, :3]).astype(np.float32)
        return (
            cv2.pointPolygonTest(px.reshape(-1, 1, 2), (float(val[0]), float(val[1])), False) >= 0
        )
    true_t = T_cam_marker[:3, 3]
    return float(np.linalg.norm(val - true_t)) <= POSE_REL_TOL * float(np.linalg.norm(true_t))


def acquisition_rate(
    rig: str,
    family: str,
    distance_m: float,
    trials: int,
    seed: int = 0,
    whycon_options: dict | None = None,
) -> dict:
    """Correct fixes within 1 s over ``trials`` flights at ``distance_m`` (``whycon_options``:
    keyword options of the WhyCon detector, to measure a variant)."""
    sc, camera, screen, fut = _setup(rig, family)
    fut.whycon_options = whycon_options
    res = [trial(sc, camera, screen, fut, distance_m, seed * 1000 + k) for k in range(trials)]
    ok = sum(r["ok"] for r in res)
    return {
        "distance_m": distance_m,
        "rate": ok / trials,
        "wrong_fixes": sum(r["wrong"] for r in res),
        "median_t_s": float(np.median([r["t_s"] for r in res if r["ok"]])) if ok else None,
    }


def acquisition_range(
    rig: str, family: str, trials: int, seed: int = 0, whycon_options: dict | None = None
) -> dict:
    """The farthest grid distance with >= 95 % correct fixes within 1 s (walk out, stop at
    the first failure), and the points measured."""
    points = []
    best = None
    for d in GRIDS_M[family]:
        p = acquisition_rate(rig, family, d, trials, seed, whycon_options)
        points.append(p)
        print(f"acquisition {rig} {family} {d:g} m: {p}", file=sys.stderr, flush=True)
        if p["rate"] < MIN_RATE:
            break
        best = d
    return {"range_m": best, "points": points}


def false_fixes(
    rig: str,
    family: str,
    frames: int,
    seed: int = 0,
    beacon_config: BeaconDetectorConfig | None = None,
    whycon_options: dict | None = None,
) -> dict:
    """Fixes on ``frames`` frames of moving textured ground with no screen in view.

    ``beacon_config``: another beacon detector configuration (the weakened one of the
    tests, whose code check is off, must give false fixes here); ``whycon_options``:
    keyword options of the WhyCon detector (the tests' weakened one)."""
    sc, camera, screen, fut = _setup(rig, family)
    if beacon_config is not None:
        fut.beacon_config = beacon_config
    fut.whycon_options = whycon_options
    rng = np.random.default_rng([seed, 0xFA15E])
    # The screen far outside the view: only ground is ever seen.
    T_world_marker = screen_pose(x_m=1e4, y_m=1e4)
    n_fix = 0
    done = 0
    period = 1.0 / sc.camera_fps
    flight_s = 4.0
    k = 0
    while done < frames:
        rig = CameraRig(camera, screen, T_world_marker, sc.image, seed=seed * 100 + k)
        history = DisplayHistory(screen)
        history.refresh_hz = sc.display_refresh_hz
        history.add(0.0, 1, fut.spec)
        speed = rng.uniform(0.5, 1.5)
        ang = rng.uniform(0, 2 * math.pi)
        flight = _Flight(
            np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(2.0, 6.0)]),
            np.array([speed * math.cos(ang), speed * math.sin(ang), 0.0]),
            rng.uniform(-math.pi, math.pi),
            math.radians(2.0),
            rng.uniform(0.3, 1.0),
            rng.uniform(0, 2 * math.pi),
        )
        fut.new_detector()
        t_end = rng.uniform(0.0, period)
        while t_end < flight_s and done < frames:
            exp = rig.expose(flight.T_world_cam(t_end), history, t_end, *flight.motion_cam(t_end))
            if fut.detect(exp.image, exp.t_mid_s, 0.0) is not None:
                n_fix += 1
            done += 1
            t_end += period
        k += 1
    return {"frames": done, "false_fixes": n_fix}


def run_keys(rigs: list[str], trials: int, false_frames: int, seed: int = 0) -> dict:
    """The perception bench's keys: acquisition_range_m (+ the points behind it) and
    false_fixes (per family, on the default rig's moving ground)."""
    ranges: dict[str, dict] = {}
    points: dict[str, dict] = {}
    for rig in rigs:
        ranges[rig], points[rig] = {}, {}
        for fam in FAMILIES:
            r = acquisition_range(rig, fam, trials, seed)
            ranges[rig][fam] = r["range_m"]
            points[rig][fam] = r["points"]
    ff = {fam: false_fixes("default", fam, false_frames, seed) for fam in FAMILIES}
    return {
        "acquisition_range_m": ranges,
        "acquisition_points": points,
        "acquisition_rule": (
            f">= {MIN_RATE:.0%} of {trials} trials per distance give a correct fix within "
            f"{WITHIN_S:g} s (beacon: within {BEACON_TOL_PX:g} px of the patch centre or "
            "inside the patch's image; "
            f"WhyCon / board: position within {POSE_REL_TOL:.0%} of the distance); grid "
            "walked outwards, stopping at the first failing distance"
        ),
        "false_fixes": {fam: v["false_fixes"] for fam, v in ff.items()},
        "false_fix_frames": {fam: v["frames"] for fam, v in ff.items()},
    }
