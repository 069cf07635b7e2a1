"""The beacon's schedule: which state a beacon shows when (pure, no clock).

One rule, shared by the simulated display, the headless agent, the browser
page and the station's detector: chip ``k`` (cyclic index into the code) is
lit from the first display refresh at or after ``t_presented + k * chip_s``.
A display therefore flips within one refresh period after the nominal chip
boundary; the station, which knows ``t_presented`` only through the
displayed-ack and clock sync, treats every instant within a guard of a
boundary as unknown (:func:`chip_label`).

States: ``+1`` the patch is dark (code "1"), ``-1`` it is light (code "0").
"""

from __future__ import annotations

import math

import numpy as np

#: Tolerance on chip boundaries so that a refresh falling exactly on a boundary
#: (6 refreshes of a 60 Hz panel = 100 ms) counts as on it despite rounding.
_EPS_S = 1e-9


def chip_index(t_since_presented_s: float, chip_s: float) -> int:
    """The nominal chip (not wrapped) at a time since presentation, s."""
    if chip_s <= 0:
        raise ValueError(f"chip_s must be > 0, got {chip_s}")
    return math.floor((t_since_presented_s + _EPS_S) / chip_s)


def state_of_chip(code: str, k: int) -> int:
    """+1 (dark) or -1 (light) for chip ``k`` of ``code`` (cyclic)."""
    return 1 if code[k % len(code)] == "1" else -1


def flip_time_s(t_presented_s: float, chip_s: float, refresh_hz: float, k: int) -> float:
    """When chip ``k`` lights up on a display refreshing at ``refresh_hz`` whose vsync
    fell at ``t_presented_s``: the first refresh at or after the nominal boundary
    (``refresh_hz`` <= 0: exactly at it)."""
    if k <= 0:
        return t_presented_s
    offset = k * chip_s
    if refresh_hz > 0:
        period = 1.0 / refresh_hz
        offset = math.ceil(offset / period - 1e-6) * period
    return t_presented_s + offset


def chips_between(
    t_presented_s: float, chip_s: float, refresh_hz: float, t0_s: float, t1_s: float
) -> list[tuple[float, float, int]]:
    """The chips on screen during [t0_s, t1_s] (both >= t_presented_s) as
    (from, to, k), clipped to the window: the true schedule of one display."""
    k = max(chip_index(t0_s - t_presented_s, chip_s), 0)
    while k > 0 and flip_time_s(t_presented_s, chip_s, refresh_hz, k) > t0_s:
        k -= 1
    out: list[tuple[float, float, int]] = []
    t = t0_s
    while True:
        nxt = flip_time_s(t_presented_s, chip_s, refresh_hz, k + 1)
        end = min(nxt, t1_s)
        if end > t or (t0_s == t1_s):
            out.append((t, end, k))
        if nxt >= t1_s:
            return out
        t, k = nxt, k + 1


def chip_label(
    code: str,
    chip_s: float,
    t_from_s: np.ndarray,
    t_to_s: np.ndarray,
    timing_error_s: float,
    refresh_s: float,
) -> np.ndarray:
    """Per sensing window [t_from, t_to] (estimated times since presentation, s): the
    state seen (+1 dark, -1 light), or 0 when a flip may fall inside it.

    A flip due at boundary B happens at a true time in [B, B + refresh_s] (the next
    refresh); the window's true times are within ``timing_error_s`` of the estimate.
    So a window is sure when no boundary lies in [t_from - e - refresh, t_to + e].
    Arrays of any matching shape; windows that may start before presentation are 0
    (the screen showed something else)."""
    a = np.asarray(t_from_s, dtype=np.float64) - timing_error_s - refresh_s
    b = np.asarray(t_to_s, dtype=np.float64) + timing_error_s
    ka = np.floor((a + _EPS_S) / chip_s)
    kb = np.floor((b + _EPS_S) / chip_s)
    bits = np.array([1 if c == "1" else -1 for c in code], dtype=np.int8)
    state = bits[(ka.astype(np.int64) % len(code))]
    return np.where((ka == kb) & (a >= 0.0), state, 0).astype(np.int8)
