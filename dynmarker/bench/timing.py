"""``dynmarker-bench timing``: invalidated frames and wrong-model poses per timing mode.

A discrete-event simulation in virtual time (pure: no clock, no sockets) of a
station changing the marker many times while a camera films the display:

* changes every 0.5–1.2 s (the controller's rate limit is 0.5 s), drawn from
  WhyCon and ArUco board configs of several sizes, ids and ratios from
  ``IdBanks`` exactly as the marker controller allocates them, so WhyCon→WhyCon,
  ArUco→ArUco and cross-family changes all occur;
* command latency station→display, a 60 Hz display that shows a config at
  the first vsync after it rendered it (sometimes one vsync later), a
  displayed-ack back over the network, and a clock-sync error on the
  reported presented time tb;
* a 30 fps camera with a 100 ms video latency and jitter; the station dates
  each frame as arrival − nominal latency, so its capture time is off by the
  jitter; pose estimation takes a few ms more.

For every frame the ground truth is the config whose true tb is the latest
before the true capture time. Each mode's ``MarkerTimeline`` (or, for mode
``none``, "the latest commanded model") pairs the frame; a pairing whose
model differs from the truth is a wrong-model pose.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
from dataclasses import asdict, dataclass

from dynmarker.control.delays import DelayBounds, timeline_margin_s
from dynmarker.control.id_banks import BankKey, IdBanks
from dynmarker.control.timeline import MarkerTimeline, TimingMode
from dynmarker.markers.specs import ArucoBoard, WhyCon

MODES = ("none", "paper-safe", "paper-optimised", "timeline", "timeline+idbanks")


@dataclass(frozen=True)
class SimParams:
    """Delays of the simulated link, seconds. Uniform ranges unless said otherwise."""

    camera_fps: float = 30.0
    video_latency_s: float = 0.100
    video_jitter_sigma_s: float = 0.002  # normal, clipped at ± video_jitter_max_s
    video_jitter_max_s: float = 0.006
    pose_s: tuple[float, float] = (0.003, 0.006)
    display_hz: float = 60.0
    command_latency_s: tuple[float, float] = (0.004, 0.012)  # station -> display
    ack_latency_s: tuple[float, float] = (0.004, 0.012)  # display -> station
    render_s: tuple[float, float] = (0.001, 0.004)
    missed_vsync_p: float = 0.3  # probability the display needs one more vsync
    clock_sync_error_s: float = 0.0015  # uniform ± on the reported tb
    change_interval_s: tuple[float, float] = (0.5, 1.2)

    def delay_bounds(self) -> DelayBounds:
        """The bounds an operator would configure from the protocol bench for this link."""
        vsync = 1.0 / self.display_hz
        d_ms_lo = self.command_latency_s[0] + self.render_s[0]
        d_ms_hi = self.command_latency_s[1] + self.render_s[1] + 2 * vsync
        d_ack_lo = self.ack_latency_s[0]
        d_ack_hi = self.ack_latency_s[1]
        return DelayBounds(
            d_ms_lo_s=d_ms_lo,
            d_ms_hi_s=d_ms_hi,
            d_mu_hi_s=d_ms_hi + d_ack_hi,
            d_ack_lo_s=d_ack_lo,
            d_ack_hi_s=d_ack_hi,
            d_cp_lo_s=self.video_latency_s - self.video_jitter_max_s + self.pose_s[0],
            d_cp_hi_s=self.video_latency_s + self.video_jitter_max_s + self.pose_s[1],
        )

    def margin_s(self) -> float:
        return timeline_margin_s(self.video_jitter_max_s, self.clock_sync_error_s)


@dataclass(frozen=True)
class _Change:
    config_id: int
    spec: WhyCon | ArucoBoard
    bank: BankKey | None
    t0_s: float
    t_received_s: float
    tb_true_s: float
    tb_reported_s: float
    tc_s: float


@dataclass(frozen=True)
class _Frame:
    t_capture_true_s: float
    t_capture_est_s: float
    t_ready_s: float


def _make_specs(
    rng: random.Random, n: int, banks: IdBanks
) -> list[tuple[WhyCon | ArucoBoard, BankKey]]:
    """Configs, consecutive ones always different, banks as the controller allocates them."""
    out: list[tuple[WhyCon | ArucoBoard, BankKey]] = []
    last_bank: dict[str, BankKey | None] = {"whycon": None, "aruco_board": None}
    prev = None
    while len(out) < n:
        if rng.random() < 0.35:
            bank = banks.next_key("whycon", last_bank["whycon"])
            outer = rng.choice([150.0, 130.0, 110.0])
            spec: WhyCon | ArucoBoard = WhyCon(
                outer_diameter_mm=outer,
                inner_diameter_mm=round(outer * banks.whycon_ratio(bank), 3),
            )
        else:
            bank = banks.next_key("aruco_board", last_bank["aruco_board"])
            side = rng.choice([1, 3, 5])
            ids = banks.aruco_bank_ids(bank.index)[: side * side]
            spec = ArucoBoard(
                dictionary=banks.dictionary,
                ids=ids,
                cols=side,
                rows=side,
                marker_length_mm=rng.choice([110.0, 40.0, 25.0]) / side**0.5,
                separation_mm=5.0,
            )
        if spec == prev:
            continue
        last_bank[bank.family] = bank
        out.append((spec, bank))
        prev = spec
    return out


def _schedule(params: SimParams, n_configs: int, seed: int) -> tuple[list[_Change], list[_Frame]]:
    rng = random.Random(seed)
    banks = IdBanks()
    specs = _make_specs(rng, n_configs, banks)
    vsync = 1.0 / params.display_hz
    vsync_phase = rng.uniform(0.0, vsync)
    changes: list[_Change] = []
    t0 = 0.2
    for k, (spec, bank) in enumerate(specs):
        t_recv = t0 + rng.uniform(*params.command_latency_s)
        ready = t_recv + rng.uniform(*params.render_s)
        tb = vsync_phase + math.ceil((ready - vsync_phase) / vsync) * vsync
        if rng.random() < params.missed_vsync_p:
            tb += vsync
        tc = tb + rng.uniform(*params.ack_latency_s)
        tb_rep = tb + rng.uniform(-params.clock_sync_error_s, params.clock_sync_error_s)
        changes.append(_Change(k, spec, bank, t0, t_recv, tb, tb_rep, tc))
        t0 += rng.uniform(*params.change_interval_s)
    t_end = t0
    period = 1.0 / params.camera_fps
    t = rng.uniform(0.0, period)
    frames: list[_Frame] = []
    while t < t_end:
        jitter = max(
            -params.video_jitter_max_s,
            min(params.video_jitter_max_s, rng.gauss(0.0, params.video_jitter_sigma_s)),
        )
        arrival = t + params.video_latency_s + jitter
        frames.append(
            _Frame(t, arrival - params.video_latency_s, arrival + rng.uniform(*params.pose_s))
        )
        t += period
    return changes, frames


def _truth(changes: list[_Change], t_capture: float) -> _Change | None:
    shown = None
    for ch in changes:
        if ch.tb_true_s <= t_capture:
            shown = ch
        else:
            break
    return shown


def simulate(
    mode: str, *, n_changes: int = 60, seed: int = 1, params: SimParams | None = None
) -> dict:
    """Run one mode over ``n_changes`` changes (n_changes + 1 configs); returns its figures."""
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; known: {', '.join(MODES)}")
    if n_changes < 1:
        raise ValueError(f"n_changes must be >= 1, got {n_changes}")
    params = params or SimParams()
    changes, frames = _schedule(params, n_changes + 1, seed)
    banks = IdBanks()
    timeline = None
    if mode != "none":
        timeline = MarkerTimeline(
            TimingMode.TIMELINE if mode.startswith("timeline") else TimingMode(mode),
            frame_period_s=1.0 / params.camera_fps,
            margin_s=params.margin_s(),
            bounds=params.delay_bounds(),
            id_banks=mode == "timeline+idbanks",
        )
    # Events: (time, order, kind, payload); at equal times acks come before poses.
    events: list[tuple[float, int, str, object]] = []
    for ch in changes:
        events.append((ch.t0_s, 0, "command", ch))
        events.append((ch.tc_s, 1, "displayed", ch))
    for fr in frames:
        events.append((fr.t_ready_s, 2, "frame", fr))
    events.sort(key=lambda e: (e[0], e[1]))

    sent: list[_Change] = []
    wrong = paired = invalid = skipped = 0
    invalid_per_change = [0] * len(changes)
    for now, _, kind, payload in events:
        if kind == "command":
            sent.append(payload)
            if timeline is not None:
                timeline.commanded(payload.config_id, payload.spec, payload.t0_s, bank=payload.bank)
            continue
        if kind == "displayed":
            if timeline is not None:
                timeline.received(payload.config_id, payload.t_received_s)
                timeline.displayed(payload.config_id, payload.tb_reported_s, payload.tc_s)
            continue
        fr = payload
        truth = _truth(changes, fr.t_capture_true_s)
        if truth is None:
            skipped += 1  # nothing on screen yet: no detection
            continue
        if mode == "none":
            cfg = sent[-1]
            paired += 1
            if cfg.spec != truth.spec:
                wrong += 1
            continue
        named = None
        if mode == "timeline+idbanks":
            named = banks.key_of_spec(truth.spec)  # what the detector reads off the image
        res = timeline.lookup(fr.t_capture_est_s, now, detected_bank=named)
        if res.ambiguous:
            invalid += 1
            k = max(ch.config_id for ch in sent if ch.t0_s <= now)
            invalid_per_change[k] += 1
            continue
        paired += 1
        if res.model_spec != truth.spec:
            wrong += 1
            timeline.note_wrong_model(res.config_id)
    # config 0 is the initial marker, not a change
    invalid_changes = invalid_per_change[1:]
    out = {
        "invalidated_frames_per_change": round(sum(invalid_changes) / n_changes, 4),
        "max_invalidated_in_one_change": max(invalid_changes),
        "wrong_model_poses": wrong,
        "poses_paired": paired,
        "frames": len(frames) - skipped,
    }
    if timeline is not None:
        out["paper_optimised_premise_holds"] = timeline.paper_optimised_premise_holds
        stats = [s for s in timeline.change_stats() if s.config_id >= 1]
        for name in ("d_ms_s", "d_mu_s", "d_cp_s", "d_cl_s", "d_diff_s", "d_wait_s"):
            vals = [getattr(s, name) for s in stats if getattr(s, name) is not None]
            if vals:
                out[name.removesuffix("_s") + "_ms"] = {
                    "median": round(1000 * statistics.median(vals), 2),
                    "max": round(1000 * max(vals), 2),
                }
    return out


def run_all(n_changes: int = 200, seed: int = 1, params: SimParams | None = None) -> dict:
    params = params or SimParams()
    bounds = params.delay_bounds()
    return {
        "changes": n_changes,
        "seed": seed,
        "camera_fps": params.camera_fps,
        "display_hz": params.display_hz,
        "video_latency_ms": 1000 * params.video_latency_s,
        "timeline_margin_ms": round(1000 * params.margin_s(), 3),
        "paper_optimised_spread_ms": round(1000 * bounds.optimised_spread_s(), 3),
        "paper_optimised_d_safety_ms": round(1000 / params.camera_fps, 3),
        "params": asdict(params),
        "modes": {m: simulate(m, n_changes=n_changes, seed=seed, params=params) for m in MODES},
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--changes", type=int, default=200, help="number of marker changes (>= 50)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", action="store_true", help="print the JSON result")
    parser.add_argument(
        "--video-jitter-max-ms",
        type=float,
        default=6.0,
        help="bound of the video latency jitter (normal, sigma = bound / 3, clipped)",
    )


def run(args: argparse.Namespace) -> int:
    if args.changes < 1:
        print("--changes must be >= 1")
        return 2
    sigma = args.video_jitter_max_ms / 3.0 / 1000.0  # the clip is at 3 sigma
    params = SimParams(
        video_jitter_max_s=args.video_jitter_max_ms / 1000.0, video_jitter_sigma_s=sigma
    )
    result = run_all(args.changes, args.seed, params)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{result['changes']} changes, margin {result['timeline_margin_ms']} ms")
    print(f"{'mode':<18} {'invalidated/change':>19} {'wrong-model poses':>18}")
    for name, m in result["modes"].items():
        print(
            f"{name:<18} {m['invalidated_frames_per_change']:>19.3f} {m['wrong_model_poses']:>18d}"
        )
    return 0
