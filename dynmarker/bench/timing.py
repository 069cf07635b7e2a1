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
* a 30 fps camera with a 100 ms video latency and jitter as a real (WiFi)
  link has it: a normal core, occasional spikes of 3-5x the jitter bound the
  station assumes, and stalls of 100-300 ms after which the held frames
  arrive in a burst; frames stay in order. The jitter is *not* clipped at
  the bound the station's margin is made from (``video_jitter_max_s``): the
  station dates each frame as arrival − nominal latency, so its capture
  time is off by whatever the link did;
* a detector model: what the station reads off a frame is drawn from what
  was on screen through a noisy decoder (ArUco markers missed, now and then
  one misread as another id; the WhyCon ratio measured with noise), and the
  bank is named from those decoded ids / that ratio with
  ``IdBanks.key_of_detection``, as the pipeline does — never from the truth.

For every frame the ground truth is the config whose true tb is the latest
before the true capture time. Each mode's ``MarkerTimeline`` (mode ``none``:
the newest commanded config) pairs the frame; a pairing whose model differs
from the truth is a wrong-model pose.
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
from dynmarker.markers.specs import ARUCO_DICTIONARIES, ArucoBoard, WhyCon

MODES = ("none", "paper-safe", "paper-optimised", "timeline", "timeline+idbanks")


@dataclass(frozen=True)
class SimParams:
    """Delays of the simulated link, seconds. Uniform ranges unless said otherwise."""

    camera_fps: float = 30.0
    video_latency_s: float = 0.100
    #: Normal core of the jitter (not clipped).
    video_jitter_sigma_s: float = 0.002
    #: The jitter bound the station assumes (its timeline margin is made from it).
    #: The link does not respect it: spikes and stalls go past it.
    video_jitter_max_s: float = 0.006
    #: Clip the normal core at ± video_jitter_max_s (only ``clipped()`` sets it).
    clip_jitter: bool = False
    #: Per frame: probability of a latency spike of ``video_spike_x`` × the bound.
    video_spike_p: float = 0.01
    video_spike_x: tuple[float, float] = (3.0, 5.0)
    #: Stalls (a WiFi link holding frames, then a burst): rate per second and length.
    video_stall_rate_hz: float = 0.05
    video_stall_s: tuple[float, float] = (0.1, 0.3)
    #: Detector model: chance each ArUco marker of the board is decoded; chance a
    #: decoded marker is read as another (random) id of the dictionary; relative
    #: noise (sigma) of the measured WhyCon inner/outer ratio.
    aruco_marker_detect_p: float = 0.9
    aruco_misread_p: float = 0.002
    whycon_ratio_noise: float = 0.02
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

    @classmethod
    def clipped(cls, **kw) -> SimParams:
        """The old, kind link: normal jitter clipped at its bound (3 sigma), no spikes or
        stalls, so the margin can never be too small. For comparison only."""
        bound = kw.get("video_jitter_max_s", cls.video_jitter_max_s)
        kw.setdefault("video_jitter_sigma_s", bound / 3.0)
        return cls(video_spike_p=0.0, video_stall_rate_hz=0.0, clip_jitter=True, **kw)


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
    frames = _frames(params, rng, t_end)
    return changes, frames


def _frames(params: SimParams, rng: random.Random, t_end: float) -> list[_Frame]:
    """Camera frames up to ``t_end`` with the link's latency: normal core, spikes,
    stalls (frames held until the stall ends, then a burst), in order."""
    period = 1.0 / params.camera_fps
    stalls: list[tuple[float, float]] = []
    if params.video_stall_rate_hz > 0:
        t = rng.expovariate(params.video_stall_rate_hz)
        while t < t_end:
            d = rng.uniform(*params.video_stall_s)
            stalls.append((t, t + d))
            t += d + rng.expovariate(params.video_stall_rate_hz)
    t = rng.uniform(0.0, period)
    frames: list[_Frame] = []
    last_arrival = -math.inf
    i_stall = 0
    while t < t_end:
        jitter = rng.gauss(0.0, params.video_jitter_sigma_s)
        if params.clip_jitter:
            jitter = max(-params.video_jitter_max_s, min(params.video_jitter_max_s, jitter))
        if params.video_spike_p > 0 and rng.random() < params.video_spike_p:
            jitter += rng.uniform(*params.video_spike_x) * params.video_jitter_max_s
        arrival = t + params.video_latency_s + jitter
        while i_stall < len(stalls) and stalls[i_stall][1] <= t:
            i_stall += 1
        if i_stall < len(stalls) and stalls[i_stall][0] <= t:
            arrival = max(arrival, stalls[i_stall][1] + params.video_latency_s)
        arrival = max(arrival, last_arrival)  # a video stream stays in order
        last_arrival = arrival
        frames.append(
            _Frame(t, arrival - params.video_latency_s, arrival + rng.uniform(*params.pose_s))
        )
        t += period
    return frames


def decode(
    spec: WhyCon | ArucoBoard, rng: random.Random, params: SimParams, banks: IdBanks
) -> tuple[bool, BankKey | None]:
    """(detected, bank named) for a frame showing ``spec``: drawn from a noisy
    decoding of the image (ids missed or misread, a noisy ratio), the bank then
    named with ``IdBanks.key_of_detection`` exactly as the pipeline names a real
    detection. A board with no marker decoded is no detection at all."""
    if isinstance(spec, WhyCon):
        ratio = spec.diameter_ratio * (1.0 + rng.gauss(0.0, params.whycon_ratio_noise))
        return True, banks.key_of_detection("whycon", diameter_ratio=ratio)
    n_ids = ARUCO_DICTIONARIES[spec.dictionary][1]
    ids = []
    for marker_id in spec.ids:
        if rng.random() >= params.aruco_marker_detect_p:
            continue
        if rng.random() < params.aruco_misread_p:
            marker_id = rng.randrange(n_ids)
        ids.append(marker_id)
    if not ids:
        return False, None
    return True, banks.key_of_detection("aruco_board", marker_ids=ids)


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
    # Mode none is the timeline's own "none" (newest commanded config), as in the station.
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
    decoder_rng = random.Random(seed * 7919 + 17)  # the same draws for every mode
    wrong = paired = invalid = skipped = 0
    named_frames = unnamed_frames = misnamed_frames = undetected = 0
    invalid_per_change = [0] * len(changes)
    for now, _, kind, payload in events:
        if kind == "command":
            sent.append(payload)
            timeline.commanded(payload.config_id, payload.spec, payload.t0_s, bank=payload.bank)
            continue
        if kind == "displayed":
            timeline.received(payload.config_id, payload.t_received_s)
            timeline.displayed(payload.config_id, payload.tb_reported_s, payload.tc_s)
            continue
        fr = payload
        truth = _truth(changes, fr.t_capture_true_s)
        if truth is None:
            skipped += 1  # nothing on screen yet: no detection
            continue
        # Every mode sees the same detections (same draws, same order); only
        # timeline+idbanks uses the bank they name.
        detected, named = decode(truth.spec, decoder_rng, params, banks)
        if not detected:
            undetected += 1
            continue
        if mode != "timeline+idbanks":
            named = None
        elif named is None:
            unnamed_frames += 1
        else:
            named_frames += 1
            misnamed_frames += named != truth.bank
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
        "wrong_model_per_1000_paired": round(1000.0 * wrong / paired, 3) if paired else None,
        "frames": len(frames) - skipped - undetected,
        "frames_undetected": undetected,
    }
    if mode == "timeline+idbanks":
        # Frames whose detection named a bank, named none (fell back to the timeline),
        # or named the wrong bank (a misread).
        out.update(
            frames_named=named_frames,
            frames_unnamed=unnamed_frames,
            frames_misnamed=misnamed_frames,
        )
    if mode != "none":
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


def capture_time_errors_s(params: SimParams, seed: int, n_changes: int) -> list[float]:
    """How late (+) or early (−) each frame's dated capture time is, s."""
    _, frames = _schedule(params, n_changes + 1, seed)
    return [f.t_capture_est_s - f.t_capture_true_s for f in frames]


def run_all(n_changes: int = 200, seed: int = 1, params: SimParams | None = None) -> dict:
    params = params or SimParams()
    bounds = params.delay_bounds()
    errs = sorted(abs(e) for e in capture_time_errors_s(params, seed, n_changes))
    margin = params.margin_s()
    return {
        "changes": n_changes,
        "link": "clipped" if params.clip_jitter else "heavy",
        "seed": seed,
        "camera_fps": params.camera_fps,
        "display_hz": params.display_hz,
        "video_latency_ms": 1000 * params.video_latency_s,
        "timeline_margin_ms": round(1000 * margin, 3),
        # The link's capture-time error against the margin made from the assumed bound.
        "capture_time_error_ms": {
            "p50": round(1000 * errs[len(errs) // 2], 2),
            "p99": round(1000 * errs[min(len(errs) - 1, int(0.99 * len(errs)))], 2),
            "max": round(1000 * errs[-1], 2),
            "beyond_margin_frac": round(sum(e > margin for e in errs) / len(errs), 4),
        },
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
        help="the jitter bound the station assumes (its timeline margin); the link's "
        "normal core has sigma = bound / 3 and is not clipped at it (see --link)",
    )
    parser.add_argument(
        "--link",
        choices=("heavy", "clipped"),
        default="heavy",
        help="heavy: spikes of 3-5x the bound and 100-300 ms stalls, as WiFi has (default); "
        "clipped: the old kind link, jitter clipped at the bound, for comparison",
    )
    parser.add_argument(
        "--spike-p", type=float, default=None, help="heavy link: chance of a spike per frame"
    )
    parser.add_argument(
        "--stall-rate-hz", type=float, default=None, help="heavy link: stalls per second"
    )


def run(args: argparse.Namespace) -> int:
    if args.changes < 1:
        print("--changes must be >= 1")
        return 2
    if not (math.isfinite(args.video_jitter_max_ms) and args.video_jitter_max_ms > 0):
        print(f"--video-jitter-max-ms must be > 0, got {args.video_jitter_max_ms}")
        return 2
    if args.spike_p is not None and not 0 <= args.spike_p <= 1:
        print(f"--spike-p must be in [0, 1], got {args.spike_p}")
        return 2
    if args.stall_rate_hz is not None and not 0 <= args.stall_rate_hz <= 10:
        print(f"--stall-rate-hz must be in [0, 10], got {args.stall_rate_hz}")
        return 2
    bound_s = args.video_jitter_max_ms / 1000.0
    kw = {"video_jitter_max_s": bound_s, "video_jitter_sigma_s": bound_s / 3.0}
    if args.link == "clipped":
        params = SimParams.clipped(**kw)
    else:
        if args.spike_p is not None:
            kw["video_spike_p"] = args.spike_p
        if args.stall_rate_hz is not None:
            kw["video_stall_rate_hz"] = args.stall_rate_hz
        params = SimParams(**kw)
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
