"""``dynmarker-station sim``: a simulated landing on a dynamic marker, no hardware.

By default the real protocol runs: the station's aiohttp server on 127.0.0.1
(ephemeral port) and a real headless display agent (``dynmarker-display``)
as a subprocess, in real time. ``--mode fast`` runs the same pipeline and
world on a virtual clock with the protocol sessions over a virtual network.
``--vehicle-link mavlink --autopilot ardupilot|px4`` flies the hardware path
instead: the vehicle as a separate MAVLink process, the station the unmodified
``run`` (``dynmarker.station.sim_hil``).
Writes a run folder (``runs/<timestamp>/``, or ``--out``): ``log.jsonl``,
``summary.json``, ``landing.png`` and with ``--video`` the camera video.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from dynmarker.sim.scenarios import SCENARIOS

SEARCH_POLICIES = ("strict", "fallback", "abort", "off")


def landing_options(policy: str = "fallback", timeout_s: float | None = None):
    """The station's LandingOptions for a search policy (``off``: no search)."""
    from dynmarker.control.search import SearchConfig
    from dynmarker.station.pipeline import LandingOptions

    if policy not in SEARCH_POLICIES:
        raise ValueError(f"search policy must be one of {', '.join(SEARCH_POLICIES)}")
    if policy == "off":
        return LandingOptions(search=None)
    if timeout_s is not None and not (math.isfinite(timeout_s) and timeout_s > 0):
        raise ValueError(f"--search-timeout-s must be > 0, got {timeout_s}")
    cfg = SearchConfig(policy=policy)
    if timeout_s is not None:
        cfg = SearchConfig(policy=policy, timeout_s=timeout_s)
    return LandingOptions(search=cfg)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mode", choices=("realtime", "fast"), default="realtime")
    parser.add_argument("--scenario", choices=tuple(SCENARIOS), default="default")
    parser.add_argument(
        "--seed", type=int, default=None, help="Monte Carlo instance (default: the scenario as is)"
    )
    parser.add_argument(
        "--screen", choices=("laptop", "tablet", "phone", "paper-13.1"), default=None
    )
    parser.add_argument("--camera", choices=("640x480", "1280x720", "320x240"), default=None)
    parser.add_argument(
        "--strategy",
        choices=("dynamic", "static_aruco", "static_whycon"),
        default="dynamic",
        help="dynamic marker, or a static baseline",
    )
    parser.add_argument(
        "--timing",
        choices=("paper-safe", "paper-optimised", "timeline", "none"),
        default="timeline",
        help="how frames are paired with marker configs; none: always the newest "
        "commanded config, as a naive station does (to measure the failure)",
    )
    banks = parser.add_mutually_exclusive_group()
    banks.add_argument("--id-banks", dest="id_banks", action="store_true", default=True)
    banks.add_argument(
        "--no-id-banks",
        dest="id_banks",
        action="store_false",
        help="configs of one family reuse the same ArUco ids and WhyCon ratio, so only "
        "the timing mode keeps a frame from being measured with the wrong config",
    )
    parser.add_argument(
        "--no-attitude",
        action="store_true",
        help="do not level poses with the autopilot's attitude telemetry (take the camera"
        " as level): the comparison that shows what the levelling buys",
    )
    parser.add_argument("--display", choices=("headless", "web"), default="headless")
    parser.add_argument(
        "--vehicle-link",
        choices=("sim", "mavlink"),
        default="sim",
        help="mavlink: the vehicle is a separate process speaking MAVLink like --autopilot"
        " and streaming its camera over HTTP, flown by the unmodified `run` path",
    )
    parser.add_argument(
        "--autopilot",
        choices=("ardupilot", "px4"),
        default="ardupilot",
        help="--vehicle-link mavlink: whose precision landing the vehicle mimics",
    )
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=0, help="0: an ephemeral port")
    parser.add_argument(
        "--token",
        default=None,
        help="access token displays must present (default: $DYNMARKER_TOKEN, else a fresh "
        "random one, printed in the display URL); lets an external agent connect",
    )
    parser.add_argument("--no-qr", action="store_true", help="--display web: no QR code")
    parser.add_argument("--max-time-s", type=float, default=None)
    parser.add_argument("--start-height-m", type=float, default=None)
    parser.add_argument(
        "--hover-height-m",
        type=float,
        default=None,
        help="tracking height before the descent (default: the scenario's, "
        "or the start height when that is given)",
    )
    parser.add_argument(
        "--start-offset-m",
        type=float,
        default=None,
        help="horizontal start offset from the screen centre (beyond the view: a search)",
    )
    parser.add_argument(
        "--search-policy",
        choices=SEARCH_POLICIES,
        default="fallback",
        help="nothing seen for 8 s: climb and fly an expanding square; when it times out"
        " strict: search on, never land without the marker (ArduPilot PLND_STRICT=2);"
        " fallback: a normal landing where it is (PX4 required mode after PLD_SRCH_TOUT);"
        " abort: hold and give up; off: no search, hold",
    )
    parser.add_argument(
        "--search-timeout-s", type=float, default=None, help="the search's timeout (40 s)"
    )
    parser.add_argument("--start-yaw-deg", type=float, default=None)
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/<time>/)")
    parser.add_argument("--video", action="store_true", help="write the camera video")
    parser.add_argument("--no-plot", action="store_true")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--quiet", action="store_true", help="no live progress")
    parser.add_argument(
        "--calibration-error",
        choices=("careful", "bad", "none"),
        default=None,
        help="how far the station's camera calibration is from the simulated lens"
        " (default: the scenario's, careful: fx/fy +-1.5 %%, principal point +-4 px,"
        " distortion +-20 %%)",
    )


def scenario_from_args(args: argparse.Namespace):
    sc = SCENARIOS[args.scenario]
    if args.seed is not None:
        sc = sc.sample(args.seed)
    over = {}
    for name, field in (
        ("screen", "screen"),
        ("camera", "camera"),
        ("max_time_s", "max_time_s"),
        ("start_height_m", "start_height_m"),
        ("start_offset_m", "start_offset_m"),
        ("start_yaw_deg", "start_yaw_deg"),
        ("hover_height_m", "hover_height_m"),
        ("calibration_error", "calibration_error"),
    ):
        v = getattr(args, name, None)
        if v is not None:
            over[field] = v
    for name, v in over.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"--{name.replace('_', '-')} must be a finite number, got {v}")
    if over.get("start_offset_m") is not None and not 0 <= over["start_offset_m"] <= 20:
        raise ValueError(f"--start-offset-m must be in [0, 20] m, got {over['start_offset_m']}")
    if over.get("start_height_m") is not None and over["start_height_m"] <= 0:
        raise ValueError(f"--start-height-m must be > 0, got {over['start_height_m']}")
    if "start_height_m" in over and "hover_height_m" not in over:
        over["hover_height_m"] = over["start_height_m"]
    if over.get("hover_height_m") is not None and not 0.3 <= over["hover_height_m"] <= 20:
        raise ValueError(f"--hover-height-m must be in [0.3, 20] m, got {over['hover_height_m']}")
    if over.get("max_time_s") is not None and not over["max_time_s"] > 0:
        raise ValueError(f"--max-time-s must be > 0, got {over['max_time_s']}")
    return sc.with_overrides(**over) if over else sc


class Progress:
    """One status line per second on stderr (a terminal gets it updated in place)."""

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()

    def __call__(self, st: dict) -> None:
        line = (
            f"t={st['t_s']:6.1f}s  z={st['z_m']:5.2f} m  xy err={100 * st['xy_error_m']:5.1f} cm  "
            f"yaw={st['yaw_error_deg']:6.1f}°  marker={st['family'] or '-':11s}  {st['phase']}"
        )
        if self.tty:
            self.stream.write("\r" + line + "   ")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def format_summary(s: dict) -> str:
    d = s.get("delays_ms", {})
    h_aruco = s.get("first_aruco_pose_height_m")

    def ms(key: str) -> str:
        v = d.get(key)
        return "-" if v is None else f"{v:.1f}"

    lines = [
        f"{'LANDED' if s['landed'] else 'NOT LANDED'} in {s['duration_s']:.1f} s "
        f"({s['mode']} mode, {s['strategy']}, scenario {s['scenario']})",
        f"  final position error  {s['final_error_cm']:.1f} cm",
        f"  final yaw error       {s['yaw_error_deg']:.1f} deg",
        f"  marker changes        {s['marker_changes']} (switch distance "
        f"{s['switch_distance_m']:.2f} m; first ArUco pose at "
        f"{'-' if h_aruco is None else h_aruco} m)",
        f"  frames                {s['frames']} ({s['frames_with_pose']} with a pose, "
        f"{s['invalidated_frames']} invalidated, {s['wrong_model_poses']} wrong-model poses)",
        f"  delays (median, ms)   d_ms {ms('d_ms_p50')}  d_mu {ms('d_mu_p50')}  "
        f"d_cp {ms('d_cp_p50')}  d_cl {ms('d_cl_p50')}  d_diff {ms('d_diff_p50')}",
    ]
    if s.get("max_tilt_deg") is not None:
        lines.append(
            f"  vehicle tilt (max)    {s['max_tilt_deg']:.1f} deg; attitude {s.get('attitude')}"
            f" ({s.get('attitude_fallback_frames', 0)} frames levelled without telemetry)"
        )
    if s.get("run_dir"):
        lines.append(f"  run folder            {s['run_dir']}")
    return "\n".join(lines)


def write_plot(run_dir: Path, result) -> Path | None:
    from dynmarker.station.plot import landing_figure, xy_track_figure

    frames = result.metrics.frames
    if not frames:
        return None
    est = [f for f in frames if f.est_p_world_m is not None]
    xy_track_figure(
        run_dir / "track_xy.png",
        [f.p_world_m for f in frames],
        [f.phase for f in frames],
        title=f"ground track ({result.summary['strategy']}, {result.summary['mode']} mode)",
    )
    return landing_figure(
        run_dir / "landing.png",
        [f.t_capture_s for f in frames],
        [f.p_world_m for f in frames],
        [f.yaw_error_deg for f in frames],
        [f.family_on_screen for f in frames],
        est_t_s=[f.t_capture_s for f in est],
        est_p_world_m=[f.est_p_world_m for f in est] if est else None,
        est_yaw_error_deg=[f.est_yaw_error_deg for f in est],
        title=f"simulated landing ({result.summary['strategy']}, {result.summary['mode']} mode)",
    )


def fly(sc, options, mode: str, prog: str, **realtime_kw):
    """One simulated landing in ``mode`` ("fast" or "realtime"); its result, or None
    (said on stderr as ``prog: why``) when the real-time rig could not start.
    ``options.progress``, when set, is ended first either way."""
    failure = None
    if mode == "fast":
        from dynmarker.station.sim_fast import run_fast

        result = run_fast(sc, options)
    else:
        from dynmarker.station.sim_realtime import RealtimeError, run_realtime

        try:
            result = run_realtime(sc, options, **realtime_kw)
        except (RealtimeError, OSError) as exc:
            result, failure = None, exc
    if options.progress is not None:
        options.progress.done()
    if failure is not None:
        print(f"{prog}: {failure}", file=sys.stderr)
    return result


def run(args: argparse.Namespace) -> int:
    from dynmarker.station.pipeline import PipelineConfig
    from dynmarker.station.runlog import default_run_dir
    from dynmarker.station.sim_fast import SimOptions

    try:
        sc = scenario_from_args(args)
        landing = landing_options(
            getattr(args, "search_policy", "fallback"), getattr(args, "search_timeout_s", None)
        )
        token = _token(args)
        if not 0 <= args.port <= 65535:
            raise ValueError(f"--port must be in [0, 65535], got {args.port}")
    except ValueError as exc:
        print(f"dynmarker-station sim: {exc}", file=sys.stderr)
        return 2
    run_dir = args.out if args.out is not None else default_run_dir()
    if getattr(args, "vehicle_link", "sim") == "mavlink":
        return _run_hil(args, sc, Path(run_dir))
    progress = None if (args.quiet or args.json) else Progress()
    options = SimOptions(
        pipeline=PipelineConfig(
            strategy=args.strategy,
            timing=args.timing,
            id_banks=args.id_banks,
            attitude="none" if args.no_attitude else "telemetry",
            landing=landing,
        ),
        run_dir=run_dir,
        video=args.video,
        progress=progress,
    )
    if args.mode == "fast":
        if args.display == "web":
            print("dynmarker-station sim: --display web needs --mode realtime", file=sys.stderr)
            return 2
    result = fly(
        sc,
        options,
        args.mode,
        "dynmarker-station sim",
        display=args.display,
        host=args.host,
        port=args.port,
        token=token,
        print_qr=not args.no_qr,
    )
    if result is None:
        return 1
    summary = result.summary
    summary["run_dir"] = str(run_dir)
    if not args.no_plot:
        png = write_plot(Path(run_dir), result)
        summary["plot"] = None if png is None else str(png)
    (Path(run_dir) / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps(summary, allow_nan=False, default=_nan_free))
    else:
        print(format_summary(summary))
    return 0 if summary["landed"] else 1


def _run_hil(args: argparse.Namespace, sc, run_dir: Path) -> int:
    """--vehicle-link mavlink: the vehicle process and the `run` path (``sim_hil``)."""
    from dynmarker.station.sim_hil import run_hil

    unsupported = [
        f"--{name.replace('_', '-')} {getattr(args, name)}"
        for name, default in (
            ("mode", "realtime"),
            ("display", "headless"),
            ("strategy", "dynamic"),
            ("timing", "timeline"),
        )
        if getattr(args, name) != default
    ]
    if not args.id_banks:
        unsupported.append("--no-id-banks")
    if unsupported:
        print(
            "dynmarker-station sim: --vehicle-link mavlink flies the `run` path as it is;"
            f" not with {', '.join(unsupported)}",
            file=sys.stderr,
        )
        return 2
    summary = run_hil(
        sc,
        args.autopilot,
        run_dir,
        scenario_name=args.scenario,
        seed=args.seed,
        max_time_s=args.max_time_s if args.max_time_s is not None else 90.0,
    )
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps(summary, allow_nan=False, default=_nan_free))
    else:
        mv = summary["mavlink"]
        print(
            f"{'LANDED' if summary['landed'] else 'NOT LANDED'} ({args.autopilot} over MAVLink,"
            f" through `run`): final error {summary['final_error_cm']} cm\n"
            f"  vehicle received {mv['vehicle_received']}\n  vehicle sent {mv['vehicle_sent']}"
        )
        for p in summary["problems"]:
            print(f"  problem: {p}")
    return 0 if summary["landed"] else 1


def _token(args: argparse.Namespace) -> str | None:
    """--token, else $DYNMARKER_TOKEN; empty (an unset compose variable) means a random one."""
    import os

    token = getattr(args, "token", None) or os.environ.get("DYNMARKER_TOKEN") or None
    # It goes into the display URL's query as is: URL-safe characters only.
    if token is not None and not re.fullmatch(r"[A-Za-z0-9._~-]{1,256}", token):
        raise ValueError(
            "--token (or $DYNMARKER_TOKEN) must be 1-256 characters of A-Z a-z 0-9 . _ ~ -"
        )
    return token


def _nan_free(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return str(v)
