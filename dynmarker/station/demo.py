"""``dynmarker-station demo`` (``make demo``): a landing only the dynamic marker makes.

The dynamic marker lands from ``DEMO_START`` (by default in real time, over real
WebSockets with a real headless display agent, as ``dynmarker-station sim``),
while the two static baselines fly from the same start in fast mode, in two
lower-priority processes alongside. At the end it prints one line per strategy
(landed or not, final error, yaw error, and why), each derived from that run's
own ``log.jsonl``, and writes ``comparison.png``: the three height tracks on one
axes, the dynamic marker's family shaded. ``DEMO_START`` is the one place that
says where the demo starts.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

from dynmarker.sim.scenarios import SCENARIOS, Scenario


@dataclass(frozen=True)
class DemoStart:
    """Where the demo's three landings start (``seed`` None: the scenario as it is)."""

    scenario: str
    start_height_m: float
    start_offset_m: float
    start_yaw_deg: float
    seed: int | None = None

    def scenario_args(self) -> argparse.Namespace:
        """The same start as ``dynmarker-station sim`` flags would give it."""
        return argparse.Namespace(
            scenario=self.scenario,
            seed=self.seed,
            start_height_m=self.start_height_m,
            start_offset_m=self.start_offset_m,
            start_yaw_deg=self.start_yaw_deg,
        )

    def build(self) -> Scenario:
        """The scenario (validated as ``sim`` validates its flags; bad values: ValueError)."""
        from dynmarker.station.sim_cli import scenario_from_args

        if self.scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.scenario!r}; known: {', '.join(SCENARIOS)}")
        return scenario_from_args(self.scenario_args())

    def describe(self) -> str:
        seed = "" if self.seed is None else f", seed {self.seed}"
        return (
            f"scenario {self.scenario}, {self.start_height_m:g} m up, {self.start_offset_m:g} m"
            f" off, {self.start_yaw_deg:g} deg yaw offset{seed}"
        )

    def sim_command(self, strategy: str = "dynamic") -> str:
        seed = "" if self.seed is None else f" --seed {self.seed}"
        return (
            f"dynmarker-station sim --scenario {self.scenario} --start-height-m"
            f" {self.start_height_m:g} --start-offset-m {self.start_offset_m:g}"
            f" --start-yaw-deg {self.start_yaw_deg:g}{seed} --strategy {strategy}"
        )


#: Where the demo starts. Today: the paper's rig (320x240 WiFi camera, 13.1" OLED,
#: 15 cm largest marker) at 2.5 m, 0.4 m off, 30 deg yaw, the scenario as it is (no
#: seed). From there a static ArUco board is too small to read: checked in fast mode
#: over seeds 0-9 at this start, it never acquired in 9 (seed 8: one pose in 80 s,
#: never landed); ``tests/station/test_demo.py`` checks this start. A static WhyCon
#: lands but cannot see the yaw (left at 30 deg); the dynamic marker landed in 10 of
#: 10 seeds (13-40 s). From 3 m the dynamic marker missed seed 8, so 2.5 m it is until
#: the range work (issue 14) is merged; then move it, e.g. to
#: ``DemoStart("default", 10.0, 2.0, 30.0)`` (and check the seeds again).
DEMO_START = DemoStart(scenario="paper", start_height_m=2.5, start_offset_m=0.4, start_yaw_deg=30.0)

STRATEGIES = ("dynamic", "static_aruco", "static_whycon")
STRATEGY_LABELS = {
    "dynamic": "dynamic marker",
    "static_aruco": "static ArUco board",
    "static_whycon": "static WhyCon",
}
STRATEGY_COLOURS = {"dynamic": "k", "static_aruco": "tab:red", "static_whycon": "tab:blue"}
#: The static WhyCon descends as the dynamic marker does: dashed, so both show.
STRATEGY_LINESTYLES = {"static_whycon": "--"}
FAMILY_NAMES = {"whycon": "WhyCon", "aruco_board": "ArUco board"}

#: As ``dynmarker-bench landing``: a landing counts when it touched down this close.
SUCCESS_RADIUS_M = 0.10
#: A touchdown with a larger yaw error "left the yaw" (the board aligns it to < 1 deg).
YAW_LEFT_DEG = 5.0
#: No pose for this long before the run ended: the track was lost (else: timeout).
LOST_TRACK_S = 2.0


@dataclass(frozen=True)
class Outcome:
    """What one run did, read from its records (``log.jsonl``)."""

    strategy: str
    landed: bool
    final_error_cm: float
    yaw_error_deg: float
    why: str

    @property
    def on_target(self) -> bool:
        """Touched down within the success radius with the yaw aligned."""
        return (
            self.landed
            and self.final_error_cm <= 100 * SUCCESS_RADIUS_M
            and self.yaw_error_deg <= YAW_LEFT_DEG
        )


def _summary(records: Sequence[dict]) -> dict:
    for r in reversed(records):
        if r.get("type") == "summary":
            return r
    raise ValueError("the run's records have no summary (did the run finish?)")


def _frames(records: Sequence[dict]) -> list[dict]:
    return [r for r in records if r.get("type") == "frame"]


def outcome_from_records(strategy: str, records: Sequence[dict]) -> Outcome:
    """Landed or not, final error, yaw error and why, from one run's log records.

    The why: ``never acquired`` (no frame paired with a marker config),
    ``yaw left at N deg`` (touched down with the yaw error above ``YAW_LEFT_DEG``),
    ``touched down N cm off``, ``lost track`` (no pose for ``LOST_TRACK_S`` before
    the end), ``timeout`` (still tracking when the time ran out), or for a good
    landing which families were acquired from which height.
    """
    s = _summary(records)
    frames = _frames(records)
    landed = bool(s["landed"])
    err_cm = float(s["final_error_cm"])
    yaw = float(s["yaw_error_deg"])
    duration_s = float(s["duration_s"])
    paired = [f for f in frames if f.get("paired") is not None]
    if not paired:
        if s.get("never_acquired"):
            why = (
                f"never acquired (no pose in {len(frames)} frames;"
                f" gave up after {duration_s:.0f} s)"
            )
        else:
            why = f"never acquired (no pose in {len(frames)} frames, {duration_s:.0f} s)"
    elif landed and yaw > YAW_LEFT_DEG:
        seen = any(f.get("est_yaw_deg") is not None for f in paired)
        why = f"yaw left at {yaw:.0f} deg" + ("" if seen else " (no pose showed the yaw)")
    elif landed and err_cm > 100 * SUCCESS_RADIUS_M:
        why = f"touched down {err_cm:.0f} cm off"
    elif landed:
        why = _acquisitions(paired)
    else:
        last = paired[-1]
        t_last = float(last["t_capture_s"])
        z_last = float(last["p_world_m"][2])
        if duration_s - t_last >= LOST_TRACK_S:
            why = (
                f"lost track at {t_last:.1f} s, {z_last:.1f} m up"
                f" (no pose for the last {duration_s - t_last:.0f} s)"
            )
        else:
            z_end = float(frames[-1]["p_world_m"][2])
            why = f"timeout after {duration_s:.0f} s, still tracking {z_end:.1f} m up"
    return Outcome(strategy, landed, err_cm, yaw, why)


def _acquisitions(paired: Sequence[dict]) -> str:
    """'WhyCon from 2.5 m, ArUco board from 0.9 m': each family's first pose."""
    parts: list[str] = []
    seen: set[str] = set()
    for f in paired:
        fam = f.get("detected_family")
        if fam is None or fam in seen:
            continue
        seen.add(fam)
        parts.append(f"{FAMILY_NAMES.get(fam, fam)} from {float(f['p_world_m'][2]):.1f} m")
    return ", ".join(parts) if parts else "landed"


def format_outcome(o: Outcome) -> str:
    return (
        f"  {STRATEGY_LABELS.get(o.strategy, o.strategy):19s} "
        f"{'LANDED' if o.landed else 'NOT LANDED':10s}  error {o.final_error_cm:5.1f} cm"
        f"  yaw {o.yaw_error_deg:5.1f} deg  {o.why}"
    )


def verdict(outcomes: Sequence[Outcome]) -> str:
    """One sentence on who landed on target, from the outcomes themselves."""
    ok = [o.strategy for o in outcomes if o.on_target]
    if ok == ["dynamic"]:
        return "Only the dynamic marker landed on target with the yaw aligned."
    if not ok:
        return "No strategy landed on target with the yaw aligned from this start."
    names = " and ".join(STRATEGY_LABELS.get(s, s) for s in ok)
    return f"Landed on target with the yaw aligned: {names}."


def track_from_records(strategy: str, records: Sequence[dict], note: str = ""):
    """The run's height track for ``plot.comparison_figure`` (family shaded: dynamic only)."""
    from dynmarker.station.plot import HeightTrack

    frames = _frames(records)
    return HeightTrack(
        label=STRATEGY_LABELS.get(strategy, strategy),
        t_s=[float(f["t_capture_s"]) for f in frames],
        z_m=[float(f["p_world_m"][2]) for f in frames],
        yaw_error_deg=[abs(float(f["yaw_deg"])) for f in frames],
        family_on_screen=[f.get("family_on_screen") for f in frames]
        if strategy == "dynamic"
        else (),
        colour=STRATEGY_COLOURS.get(strategy, "0.3"),
        linestyle=STRATEGY_LINESTYLES.get(strategy, "-"),
        note=note,
    )


def _short_note(o: Outcome) -> str:
    if o.landed:
        return f"landed, {o.final_error_cm:.1f} cm, yaw {o.yaw_error_deg:.1f} deg"
    return o.why.split(" (")[0]


# --- running -------------------------------------------------------------------


def _lower_priority() -> None:
    """The comparison processes yield the CPU to the real-time landing."""
    try:
        os.nice(10)
    except OSError:
        pass


def run_static(scenario: Scenario, strategy: str, run_dir: str) -> str:
    """One fast-mode landing with ``strategy``; its records go to ``run_dir``."""
    from dynmarker.station.pipeline import PipelineConfig
    from dynmarker.station.sim_fast import SimOptions, run_fast

    run_fast(scenario, SimOptions(pipeline=PipelineConfig(strategy=strategy), run_dir=run_dir))
    return run_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--mode",
        choices=("realtime", "fast"),
        default="realtime",
        help="how the dynamic landing runs (the static comparisons always run in fast mode)",
    )
    parser.add_argument("--scenario", choices=tuple(SCENARIOS), default=DEMO_START.scenario)
    parser.add_argument("--start-height-m", type=float, default=DEMO_START.start_height_m)
    parser.add_argument("--start-offset-m", type=float, default=DEMO_START.start_offset_m)
    parser.add_argument("--start-yaw-deg", type=float, default=DEMO_START.start_yaw_deg)
    parser.add_argument("--seed", type=int, default=DEMO_START.seed)
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/<time>/)")
    parser.add_argument("--quiet", action="store_true", help="no live progress")


def run(args: argparse.Namespace) -> int:
    from dynmarker.station.runlog import default_run_dir, read_log

    start = DemoStart(
        args.scenario, args.start_height_m, args.start_offset_m, args.start_yaw_deg, args.seed
    )
    try:
        sc = start.build()
    except ValueError as exc:
        print(f"dynmarker-station demo: {exc}", file=sys.stderr)
        return 2
    run_dir = Path(args.out if args.out is not None else default_run_dir())
    dirs = {s: run_dir / s for s in STRATEGIES}
    print(f"demo: {start.describe()}", flush=True)
    print(
        "  the dynamic marker lands "
        + (
            "in real time (WebSockets, headless display agent)"
            if args.mode == "realtime"
            else "in fast mode"
        )
        + "; static ArUco and static WhyCon fly the same start in fast mode alongside",
        flush=True,
    )
    # spawn: the pool's processes start clean, whatever threads this one runs.
    with ProcessPoolExecutor(
        max_workers=2, mp_context=get_context("spawn"), initializer=_lower_priority
    ) as pool:
        futures: dict[str, Future] = {
            s: pool.submit(run_static, sc, s, str(dirs[s])) for s in STRATEGIES[1:]
        }
        code = _run_dynamic(sc, args.mode, dirs["dynamic"], quiet=args.quiet)
        if code is not None:
            for f in futures.values():
                f.cancel()
            return code
        errors = {}
        for s, f in futures.items():
            try:
                f.result()
            except Exception as exc:  # noqa: BLE001 - reported, the demo still prints the rest
                errors[s] = f"{type(exc).__name__}: {exc}"
    outcomes: list[Outcome] = []
    tracks = []
    print(f"\nFrom the same start ({start.describe()}):")
    for s in STRATEGIES:
        if s in errors:
            print(f"  {STRATEGY_LABELS[s]:19s} the comparison run failed: {errors[s]}")
            continue
        records = read_log(dirs[s])
        o = outcome_from_records(s, records)
        outcomes.append(o)
        tracks.append(track_from_records(s, records, _short_note(o)))
        print(format_outcome(o))
    print(verdict(outcomes))
    from dynmarker.station.plot import write_comparison_figure

    png = write_comparison_figure(
        run_dir / "comparison.png", tracks, title=f"one start, three markers ({start.describe()})"
    )
    (run_dir / "comparison.json").write_text(
        json.dumps(
            {
                "start": vars(start.scenario_args()),
                "outcomes": [vars(o) | {"on_target": o.on_target} for o in outcomes],
                "errors": errors,
            },
            indent=2,
        )
        + "\n"
    )
    print(f"  plot: {png}   runs: {run_dir}/{{{','.join(STRATEGIES)}}}")
    print(f"  one of them again: {start.sim_command('static_aruco')} --mode fast")
    dyn = next((o for o in outcomes if o.strategy == "dynamic"), None)
    return 0 if dyn is not None and dyn.on_target and not errors else 1


def _run_dynamic(sc: Scenario, mode: str, run_dir: Path, *, quiet: bool) -> int | None:
    """The dynamic landing with live progress and its summary; an exit code if it failed."""
    from dynmarker.station.pipeline import PipelineConfig
    from dynmarker.station.sim_cli import Progress, fly, format_summary, write_plot
    from dynmarker.station.sim_fast import SimOptions

    progress = None if quiet else Progress()
    options = SimOptions(
        pipeline=PipelineConfig(strategy="dynamic"), run_dir=run_dir, progress=progress
    )
    result = fly(sc, options, mode, "dynmarker-station demo")
    if result is None:
        return 1
    summary = result.summary
    summary["run_dir"] = str(run_dir)
    png = write_plot(run_dir, result)
    summary["plot"] = None if png is None else str(png)
    print(format_summary(summary), flush=True)
    return None
