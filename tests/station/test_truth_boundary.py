"""The station is given observations, never the world's truth (issue 12).

Two checks: (1) the station-side packages import nothing of the simulator;
(2) a fast landing whose scenario carries sentinel values for every true
timing parameter and a careful calibration error: no value that reaches the
pipeline — its config, the margins it is set, the capture times it is given,
its camera model, the types of its arguments — equals or is derived from them.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
import subprocess
import sys

import numpy as np

from dynmarker.sim.scenarios import scenario
from dynmarker.station import pipeline as pipeline_mod
from dynmarker.station.sim_fast import FastSim, SimOptions

STATION_SIDE = ["dynmarker.protocol", "dynmarker.control", "dynmarker.vision"]


def _modules(package: str) -> list[str]:
    pkg = importlib.import_module(package)
    return [m.name for m in pkgutil.walk_packages(pkg.__path__, package + ".")]


def test_station_side_never_imports_the_simulator():
    modules = [
        "dynmarker.station.pipeline",
        "dynmarker.station.video_timing",
        "dynmarker.cameras.latency",
        "dynmarker.cameras.frame_timing",
    ] + [m for p in STATION_SIDE for m in _modules(p)]
    # One fresh interpreter per module would be exact but slow; one interpreter that
    # records sys.modules after each import says which module pulled dynmarker.sim in.
    code = (
        "import importlib, sys\n"
        "for m in sys.argv[1:]:\n"
        "    importlib.import_module(m)\n"
        "    bad = sorted(x for x in sys.modules if x.startswith('dynmarker.sim'))\n"
        "    if bad:\n"
        "        print(m, '->', ','.join(bad))\n"
        "        break\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, *modules],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert len(modules) > 20
    assert out.stdout.strip() == ""


# --- sentinels ---------------------------------------------------------------

SENTINELS = {
    "video_latency_s": 0.1234567,
    "video_jitter_s": 0.0087654,
    "presentation_delay_s": 0.0061357,
    "net_delay_s": 0.0023456,
    "net_delay_up_s": 0.0034567,
    "display_clock_offset_s": 1.3579246,
    "display_clock_step_s": 0.0456789,
}


def _derived(v: float) -> list[float]:
    """Values a leaky driver would compute from a true parameter."""
    out = []
    for k in (0.5, 1.0, 2.0, 3.0, 4.0, 5.0):
        out += [k * v, k * v + 0.002, k * v + 0.005]
    return out


FORBIDDEN = [d for v in SENTINELS.values() for d in _derived(v)]


def _floats(obj, path="config"):
    """Every float inside a (nested) dataclass, with its path."""
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            yield from _floats(getattr(obj, f.name), f"{path}.{f.name}")
    elif isinstance(obj, float):
        yield path, obj
    elif isinstance(obj, (tuple, list)):
        for i, x in enumerate(obj):
            yield from _floats(x, f"{path}[{i}]")


def _is_forbidden(x: float) -> bool:
    return any(abs(x - f) < 1e-9 for f in FORBIDDEN)


class Spy:
    """Records every call into the pipeline and the arrival of every frame."""

    def __init__(self, monkeypatch):
        self.calls: list[tuple[str, tuple]] = []
        self.arrivals: list[float] = []
        self.captures: list[float] = []
        self.margins: list[tuple[float, float]] = []
        P = pipeline_mod.StationPipeline
        for name in ("process_frame", "on_display_event", "on_show_sent", "start"):
            orig = getattr(P, name)

            def wrapper(inner_self, *args, _orig=orig, _name=name):
                self.calls.append((_name, args))
                if _name == "process_frame":
                    self.captures.append(args[1])
                return _orig(inner_self, *args)

            monkeypatch.setattr(P, name, wrapper)
        orig_set = P.set_timing_errors

        def set_errors(inner_self, cap, sync):
            self.margins.append((cap, sync))
            return orig_set(inner_self, cap, sync)

        monkeypatch.setattr(P, "set_timing_errors", set_errors)
        orig_process = FastSim._process

        def process(sim, frame, truth):
            self.arrivals.append(frame.t_arrive_s)
            return orig_process(sim, frame, truth)

        monkeypatch.setattr(FastSim, "_process", process)


def test_no_true_parameter_reaches_the_pipeline(monkeypatch):
    sc = scenario("default").with_overrides(
        **SENTINELS,
        display_clock_step_at_s=1.0,
        calibration_error="careful",
        start_height_m=1.6,
        hover_height_m=1.5,
        max_time_s=5.0,
        seed=4,
    )
    spy = Spy(monkeypatch)
    sim = FastSim(sc, SimOptions(log_frames=False))
    sim.run()
    pipe = sim.pipeline
    # 1. The configuration holds no true value (nor a bound computed from one).
    leaks = [(p, x) for p, x in _floats(pipe.config) if _is_forbidden(x)]
    assert leaks == []
    # 2. Neither do the margins the driver set from its measurements.
    assert len(spy.margins) == len(spy.captures) > 50
    assert not any(_is_forbidden(c) or _is_forbidden(s) for c, s in spy.margins)
    # 3. The capture times are not "arrival - true latency" (nor that less jitter):
    #    the station's belief differs from the truth on every frame.
    lat = np.array(spy.arrivals) - np.array(spy.captures)
    assert len(lat) == len(spy.captures)
    truth_based = np.array(_derived(SENTINELS["video_latency_s"]))
    assert np.min(np.abs(lat[:, None] - truth_based[None, :])) > 1e-7
    # 4. The station's camera is its calibration, not the rendering lens.
    assert pipe.camera is not sim.rig.camera
    assert not np.allclose(pipe.camera.K, sim.rig.camera.K)
    # 5. Only observations and protocol objects cross: nothing of dynmarker.sim.
    for name, args in spy.calls:
        for a in args:
            assert not type(a).__module__.startswith("dynmarker.sim"), (name, type(a))
    kinds = {name for name, _ in spy.calls}
    assert {"process_frame", "on_display_event", "on_show_sent", "start"} <= kinds


def test_the_sentinel_check_catches_a_leak(monkeypatch):
    """The same checks fail on a driver that stamps frames with the true latency."""
    sc = scenario("default").with_overrides(
        **SENTINELS, start_height_m=1.6, hover_height_m=1.5, max_time_s=1.5, seed=4
    )
    spy = Spy(monkeypatch)
    sim = FastSim(sc, SimOptions(log_frames=False))

    def leaky_stamp(t_arrive_s, _orig=sim.video_timing.stamp):
        s = _orig(t_arrive_s)
        return dataclasses.replace(s, t_capture_s=t_arrive_s - sc.video_latency_s)

    sim.video_timing.stamp = leaky_stamp
    sim.run()
    lat = np.array(spy.arrivals) - np.array(spy.captures)
    assert len(lat) > 10
    assert np.min(np.abs(lat - SENTINELS["video_latency_s"])) < 1e-9
