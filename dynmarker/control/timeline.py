"""The a(t) timeline: which marker model was on screen when a frame was captured.

For each config k the station records t0 (``show`` sent), t_received and tb
(on screen, the display's presented time mapped to station time by clock
sync), tc (displayed-ack arrival) and ta (when the detector holds model k;
in dynmarker models are looked up per frame, so ta = t0 unless the caller
measures otherwise). ``lookup`` answers, for one frame, the config to pair
with or *ambiguous*; ambiguous frames must never be paired with a model.

Modes (``TimingMode``):

* ``paper-safe``: the paper's eq. (d_wait = max(d_cl, d_mu)): every pose
  ready within d_wait after t0(k) is dropped, later ones use model k. Uses the
  pose-ready time ``now_s``, as the paper did (it had no capture times).
* ``paper-optimised``: the paper's d_wait = d_fu + d_safety, d_safety = one
  camera frame, with the model switch moved to just after tc as the paper
  describes: poses ready before t_sw(k) = max(tc − d_ack_hi, t0 + d_ms_lo) +
  d_cp_lo still show config k−1; those in [t_sw, t_sw + d_wait) are dropped.
  Safe only while ``DelayBounds.optimised_spread_s()`` ≤ d_fu + d_safety.
* ``timeline`` (default): uses the frame's capture time t. Config k was on
  screen if t ≥ tb(k) + margin and config k+1 was not yet: either tb(k+1) is
  known and t < tb(k+1) − margin, or it is not known and t + margin <
  t0(k+1) + min_display_delay (nothing is on screen before it was sent).
  Otherwise ambiguous — including while a config's displayed-ack is awaited.
* ``none``: no timing logic, as a naive station has: every frame is paired
  with the newest commanded config, whatever the frame's capture time, and
  whatever a detection names (the paper's failure case, kept to measure it).

Id banks on top of every mode but ``none``: a detection that names its config by itself
(``detected_bank`` from ``IdBanks.key_of_detection``, or an exact
``detected_config_id``) is paired with the named config with no waiting — but
only with a config that was commanded and can be on screen at t (sent by
then, not certainly superseded by a later config's tb), and never with a
model it did not name: if the name fits several live configs with different
models, the frame is ambiguous.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

from dynmarker.control.delays import DelayBounds
from dynmarker.control.id_banks import BankKey
from dynmarker.markers.specs import ArucoBoard, Blank, WhyCon

ModelSpec = WhyCon | ArucoBoard | Blank


class TimingMode(StrEnum):
    PAPER_SAFE = "paper-safe"
    PAPER_OPTIMISED = "paper-optimised"
    TIMELINE = "timeline"
    NONE = "none"


@dataclass(frozen=True)
class Lookup:
    """Answer for one frame. ``config_id``/``model_spec`` are None when ``ambiguous``."""

    config_id: int | None
    model_spec: ModelSpec | None
    ambiguous: bool
    reason: str
    by_bank: bool = False


@dataclass(frozen=True)
class ChangeStats:
    """Everything measured about one config change, seconds (None: not measured yet).

    d_fu = ta − t0, d_ms = tb − t0, d_mu = tc − t0, d_cp = td − tb with td the
    first pose paired with this config, d_cl = d_ms + d_cp, d_diff = d_cl − d_mu,
    d_wait the mode's waiting time for this change (timeline: 2·margin, the
    capture-time window that is dropped; 0 with id banks). Since td is the
    first *paired* pose, d_cp includes whatever the mode made the change wait.
    """

    config_id: int
    t0_s: float
    d_fu_s: float
    d_ms_s: float | None
    d_mu_s: float | None
    d_cp_s: float | None
    d_cl_s: float | None
    d_diff_s: float | None
    d_wait_s: float
    frames_invalidated: int
    poses_paired: int
    wrong_model_poses: int


@dataclass
class _Config:
    config_id: int
    model_spec: ModelSpec
    bank: BankKey | None
    t0_s: float
    ta_s: float
    t_received_s: float | None = None
    tb_s: float | None = None
    tc_s: float | None = None
    td_s: float | None = None
    invalidated: int = 0
    paired: int = 0
    wrong: int = 0


def _finite(name: str, v: float) -> float:
    if not (isinstance(v, int | float) and math.isfinite(v)):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    return float(v)


class MarkerTimeline:
    """The configs sent to one display and when each was on screen; pure, times are arguments.

    ``frame_period_s``: camera frame period (d_frame, and d_safety of
    paper-optimised unless ``d_safety_s`` is given). ``margin_s``: the timeline
    mode's margin around tb (see ``delays.timeline_margin_s``). ``bounds``:
    delay bounds the paper modes need, widened by every measured change when
    ``learn_bounds``. ``min_display_delay_s``: smallest possible tb − t0
    (0 is always safe). ``max_configs``: how many configs are kept.
    ``id_banks``: detections are expected to name their configs (``lookup`` with
    ``detected_bank``); only changes the reported d_wait of banked configs to 0.
    """

    def __init__(
        self,
        mode: TimingMode | str = TimingMode.TIMELINE,
        *,
        frame_period_s: float,
        margin_s: float = 0.015,
        bounds: DelayBounds | None = None,
        learn_bounds: bool = True,
        d_safety_s: float | None = None,
        min_display_delay_s: float = 0.0,
        max_configs: int = 256,
        id_banks: bool = False,
    ) -> None:
        try:
            self.mode = TimingMode(mode)
        except ValueError:
            raise ValueError(
                f"unknown timing mode {mode!r}; known: {', '.join(m.value for m in TimingMode)}"
            ) from None
        if not (_finite("frame_period_s", frame_period_s) > 0):
            raise ValueError(f"frame_period_s must be positive, got {frame_period_s}")
        for name, v in (("margin_s", margin_s), ("min_display_delay_s", min_display_delay_s)):
            if _finite(name, v) < 0:
                raise ValueError(f"{name} must be >= 0, got {v}")
        if max_configs < 2:
            raise ValueError(f"max_configs must be >= 2, got {max_configs}")
        self.frame_period_s = float(frame_period_s)
        self.margin_s = float(margin_s)
        self.bounds = bounds or DelayBounds()
        self.learn_bounds = learn_bounds
        self.d_safety_s = (
            self.frame_period_s if d_safety_s is None else _finite("d_safety_s", d_safety_s)
        )
        self.min_display_delay_s = float(min_display_delay_s)
        self.max_configs = max_configs
        self.id_banks = id_banks
        self._configs: list[_Config] = []
        self._by_id: dict[int, _Config] = {}
        # stats of configs dropped from the window; bounded so a long flight stays small
        self._stats_done: deque[ChangeStats] = deque(maxlen=8192)
        self.frames_before_first = 0

    @property
    def paper_optimised_premise_holds(self) -> bool:
        """Whether the paper's optimised rule is safe with the current bounds: the first
        new-marker pose may move by ``bounds.optimised_spread_s()`` once tc is known,
        and d_wait = d_fu + d_safety must cover it (d_fu taken as 0, its worst case).
        The station should warn when this is False and use ``timeline`` instead."""
        return self.bounds.optimised_spread_s() <= self.d_safety_s

    # -- events ---------------------------------------------------------------------

    def commanded(
        self,
        config_id: int,
        model_spec: ModelSpec,
        t0_s: float,
        *,
        bank: BankKey | None = None,
        ta_s: float | None = None,
    ) -> None:
        """Config ``config_id`` with model a_k was sent at ``t0_s``. ``bank``: what its
        detections name (``MarkerCommand.bank``). ``ta_s``: when the detector held the
        model (None: at t0, as in dynmarker where models are looked up per frame)."""
        t0_s = _finite("t0_s", t0_s)
        if config_id in self._by_id:
            raise ValueError(f"config_id {config_id} was already commanded")
        if self._configs and t0_s < self._configs[-1].t0_s:
            raise ValueError(
                f"t0_s {t0_s} of config {config_id} is before t0 of config "
                f"{self._configs[-1].config_id} ({self._configs[-1].t0_s}): "
                "commands must be in order"
            )
        ta = t0_s if ta_s is None else _finite("ta_s", ta_s)
        if ta < t0_s:
            raise ValueError(f"ta_s {ta} is before t0_s {t0_s}")
        cfg = _Config(config_id, model_spec, bank, t0_s, ta)
        self._configs.append(cfg)
        self._by_id[config_id] = cfg
        while len(self._configs) > self.max_configs:
            old = self._configs.pop(0)
            del self._by_id[old.config_id]
            self._stats_done.append(self._stats_of(old))

    def received(self, config_id: int, t_received_s: float) -> None:
        """The display's received-ack for ``config_id`` (its receive time in station time)."""
        cfg = self._get(config_id)
        if cfg.t_received_s is None:
            cfg.t_received_s = _finite("t_received_s", t_received_s)

    def displayed(self, config_id: int, tb_s: float, tc_s: float) -> None:
        """The display's displayed-ack: on screen at ``tb_s`` (station time, via clock
        sync), ack received at ``tc_s``. A repeated ack for the same config is ignored."""
        cfg = self._get(config_id)
        tb_s, tc_s = _finite("tb_s", tb_s), _finite("tc_s", tc_s)
        if cfg.tb_s is not None:
            return
        if tc_s < cfg.t0_s:
            raise ValueError(f"tc_s {tc_s} of config {config_id} is before its t0_s {cfg.t0_s}")
        cfg.tb_s, cfg.tc_s = tb_s, tc_s
        if self.learn_bounds:
            self.bounds = self.bounds.widened(
                d_ms_s=tb_s - cfg.t0_s, d_mu_s=tc_s - cfg.t0_s, d_ack_s=tc_s - tb_s
            )

    def note_wrong_model(self, config_id: int) -> None:
        """Count a pose paired with ``config_id`` that ground truth says was wrong
        (simulator and benchmarks only: the live station cannot know)."""
        self._get(config_id).wrong += 1

    def _get(self, config_id: int) -> _Config:
        try:
            return self._by_id[config_id]
        except KeyError:
            raise ValueError(
                f"unknown config_id {config_id} (never commanded, or too old)"
            ) from None

    # -- queries --------------------------------------------------------------------

    def model_of(self, config_id: int) -> ModelSpec:
        return self._get(config_id).model_spec

    @property
    def latest_config_id(self) -> int | None:
        return self._configs[-1].config_id if self._configs else None

    def lookup(
        self,
        t_capture_s: float,
        now_s: float,
        *,
        detected_bank: BankKey | None = None,
        detected_config_id: int | None = None,
    ) -> Lookup:
        """The config to pair a frame captured at ``t_capture_s`` with, for a pose ready at
        ``now_s``; or ambiguous. Counts the answer into the per-change stats."""
        t = _finite("t_capture_s", t_capture_s)
        now = _finite("now_s", now_s)
        if self.mode == TimingMode.NONE:
            result = self._lookup_newest()
        elif detected_config_id is not None or detected_bank is not None:
            result = self._lookup_named(t, detected_bank, detected_config_id)
        elif self.mode == TimingMode.TIMELINE:
            result = self._lookup_timeline(t)
        elif self.mode == TimingMode.PAPER_SAFE:
            result = self._lookup_paper_safe(now)
        else:
            result = self._lookup_paper_optimised(now)
        self._count(result, now)
        return result

    def _count(self, result: Lookup, now: float) -> None:
        if not result.ambiguous:
            cfg = self._by_id[result.config_id]
            cfg.paired += 1
            if cfg.td_s is None:
                cfg.td_s = now
            return
        # An invalidated frame belongs to the change in effect when its pose was ready.
        for cfg in reversed(self._configs):
            if cfg.t0_s <= now:
                cfg.invalidated += 1
                return
        self.frames_before_first += 1

    def _ambiguous(self, reason: str) -> Lookup:
        return Lookup(None, None, True, reason)

    def _pair(self, cfg: _Config, reason: str, by_bank: bool = False) -> Lookup:
        return Lookup(cfg.config_id, cfg.model_spec, False, reason, by_bank)

    def _lookup_newest(self) -> Lookup:
        if not self._configs:
            return self._ambiguous("nothing commanded yet")
        return self._pair(self._configs[-1], "newest commanded config (no timing logic)")

    def _lookup_timeline(self, t: float) -> Lookup:
        m = self.margin_s
        for cfg in reversed(self._configs):
            if cfg.t0_s + self.min_display_delay_s > t + m:
                continue  # sent after the frame was captured: cannot be on it
            if cfg.tb_s is None:
                return self._ambiguous(f"awaiting displayed-ack of config {cfg.config_id}")
            if t >= cfg.tb_s + m:
                return self._pair(cfg, f"on screen since tb={cfg.tb_s:.4f}")
            if t < cfg.tb_s - m:
                continue  # captured before config was on screen: look at the one before
            return self._ambiguous(f"within ±{m * 1000:.1f} ms of config {cfg.config_id}'s tb")
        return self._ambiguous("no config known to be on screen at capture time")

    def _lookup_paper_safe(self, now: float) -> Lookup:
        for cfg in reversed(self._configs):
            if cfg.t0_s > now:
                continue
            d_wait = self.bounds.paper_safe_wait_s(self.frame_period_s, cfg.ta_s - cfg.t0_s)
            if now >= cfg.t0_s + d_wait:
                return self._pair(cfg, f"after d_wait={d_wait * 1000:.1f} ms")
            return self._ambiguous(
                f"within d_wait={d_wait * 1000:.1f} ms of config {cfg.config_id}"
            )
        return self._ambiguous("nothing commanded yet")

    def _optimised_switch_s(self, cfg: _Config) -> tuple[float, bool]:
        """(t_sw, known): poses ready before t_sw still show the previous config."""
        b = self.bounds
        if cfg.tc_s is None:
            return cfg.t0_s + b.d_ms_lo_s + b.d_cp_lo_s, False
        return max(cfg.tc_s - b.d_ack_hi_s, cfg.t0_s + b.d_ms_lo_s) + b.d_cp_lo_s, True

    def _lookup_paper_optimised(self, now: float) -> Lookup:
        for cfg in reversed(self._configs):
            if cfg.t0_s > now:
                continue
            t_sw, known = self._optimised_switch_s(cfg)
            if now < t_sw:
                continue  # frames still in flight show the previous config
            if not known:
                return self._ambiguous(f"awaiting displayed-ack of config {cfg.config_id}")
            d_wait = (cfg.ta_s - cfg.t0_s) + self.d_safety_s
            if now < t_sw + d_wait:
                return self._ambiguous(
                    f"within d_wait={d_wait * 1000:.1f} ms of config {cfg.config_id}"
                )
            return self._pair(cfg, "after d_fu + d_safety")
        return self._ambiguous("nothing commanded yet")

    def _lookup_named(self, t: float, bank: BankKey | None, config_id: int | None) -> Lookup:
        if config_id is not None and config_id not in self._by_id:
            return self._ambiguous(f"detection names config {config_id}, which was not commanded")
        m = self.margin_s
        live: list[_Config] = []
        for cfg in reversed(self._configs):
            names_it = (config_id is None or cfg.config_id == config_id) and (
                bank is None or cfg.bank == bank
            )
            if names_it:
                sent = cfg.t0_s + self.min_display_delay_s <= t + m
                not_yet = cfg.tb_s is not None and t < cfg.tb_s - m
                if sent and not not_yet:
                    live.append(cfg)
            if cfg.tb_s is not None and cfg.tb_s + m <= t:
                break  # certainly on screen by t: every earlier config was gone
        if not live:
            return self._ambiguous("detection names no config that can be on screen")
        if any(c.model_spec != live[0].model_spec for c in live[1:]):
            ids = ", ".join(str(c.config_id) for c in live)
            return self._ambiguous(f"detection fits configs {ids} with different models")
        return self._pair(live[0], "named by the detection", by_bank=True)

    # -- stats ----------------------------------------------------------------------

    def _d_wait_s(self, cfg: _Config) -> float:
        d_fu = cfg.ta_s - cfg.t0_s
        if self.id_banks and cfg.bank is not None:
            return 0.0  # a detection names its config: nothing to wait for
        if self.mode == TimingMode.PAPER_SAFE:
            return self.bounds.paper_safe_wait_s(self.frame_period_s, d_fu)
        if self.mode == TimingMode.PAPER_OPTIMISED:
            return d_fu + self.d_safety_s
        if self.mode == TimingMode.NONE:
            return 0.0  # waits for nothing: that is its failure
        return 2.0 * self.margin_s

    def _stats_of(self, cfg: _Config) -> ChangeStats:
        d_ms = None if cfg.tb_s is None else cfg.tb_s - cfg.t0_s
        d_mu = None if cfg.tc_s is None else cfg.tc_s - cfg.t0_s
        d_cp = None if (cfg.td_s is None or cfg.tb_s is None) else cfg.td_s - cfg.tb_s
        d_cl = None if (d_ms is None or d_cp is None) else d_ms + d_cp
        d_diff = None if (d_cl is None or d_mu is None) else d_cl - d_mu
        return ChangeStats(
            config_id=cfg.config_id,
            t0_s=cfg.t0_s,
            d_fu_s=cfg.ta_s - cfg.t0_s,
            d_ms_s=d_ms,
            d_mu_s=d_mu,
            d_cp_s=d_cp,
            d_cl_s=d_cl,
            d_diff_s=d_diff,
            d_wait_s=self._d_wait_s(cfg),
            frames_invalidated=cfg.invalidated,
            poses_paired=cfg.paired,
            wrong_model_poses=cfg.wrong,
        )

    def change_stats(self) -> list[ChangeStats]:
        """Stats of the configs so far (the last 8192 dropped from the window too), oldest first."""
        return list(self._stats_done) + [self._stats_of(c) for c in self._configs]
