"""The headless agent's beacon: it blinks its code on the display's refresh clock.

A beacon's first frame (chip 0) is presented like any other show; after that
the agent flips the framebuffer between the two states at the instants of the
shared schedule (:func:`dynmarker.markers.beacon.flip_time_s`: chip ``k`` from
the first refresh at or after ``t_presented + k * chip_s``), as the browser
page does on its animation frames (``display_web/main.js``, ``beaconFrame``).
Only flips that change the state touch the framebuffer.
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dynmarker.markers.beacon import flip_time_s, state_of_chip
from dynmarker.markers.render import render_beacon
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import Beacon


@dataclass(frozen=True)
class BeaconFlip:
    """The framebuffer changed state: chip ``k`` (not wrapped), dark or light, when
    (agent clock, s), and the nominal instant of the schedule it answers."""

    k: int
    dark: bool
    t_s: float
    t_nominal_s: float


async def blink(
    spec: Beacon,
    screen: ScreenGeometry,
    framebuffer: np.ndarray,
    t_presented_s: float,
    refresh_hz: float,
    now: Callable[[], float],
    flips: deque[BeaconFlip],
) -> None:
    """Flip ``framebuffer`` (chip 0 already on it) until cancelled; log each flip."""
    images = {
        dark: await asyncio.to_thread(render_beacon, spec, screen, dark) for dark in (True, False)
    }
    chip_s = spec.chip_ms / 1000.0
    shown = state_of_chip(spec.code, 0) > 0
    k = 0
    while True:
        k += 1
        dark = state_of_chip(spec.code, k) > 0
        if dark == shown:
            continue  # the same state: nothing to draw at this boundary
        t_flip = flip_time_s(t_presented_s, chip_s, refresh_hz, k)
        await _sleep_until(t_flip, now)
        np.copyto(framebuffer, images[dark])
        shown = dark
        flips.append(BeaconFlip(k, dark, now(), t_flip))


async def _sleep_until(t_s: float, now: Callable[[], float]) -> None:
    # asyncio's sleep may wake a little early (its clock resolution): top up with
    # short sleeps so a flip is never drawn before its refresh.
    while True:
        dt = t_s - now()
        if dt <= 0:
            return
        await asyncio.sleep(dt if dt > 0.002 else 0.0005)
