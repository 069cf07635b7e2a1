"""Reconnect delays as a pure generator; the asyncio layer only sleeps."""

from __future__ import annotations

import random
from collections.abc import Iterator


def backoff(
    initial_s: float = 0.1,
    max_s: float = 5.0,
    factor: float = 2.0,
    jitter: float = 0.2,
    rng: random.Random | None = None,
) -> Iterator[float]:
    """Delays before each reconnect attempt: initial, ×factor each time, capped at max.

    With ``rng`` each delay is spread by ±``jitter`` (a fraction) so many
    displays restarted together do not reconnect in lock-step; without it the
    sequence is deterministic.
    """
    if initial_s <= 0 or max_s < initial_s or factor < 1 or not 0 <= jitter < 1:
        raise ValueError(
            f"need 0 < initial_s <= max_s, factor >= 1, 0 <= jitter < 1; got "
            f"{initial_s}, {max_s}, {factor}, {jitter}"
        )
    delay = initial_s
    while True:
        yield delay * (1 + jitter * (2 * rng.random() - 1)) if rng is not None else delay
        delay = min(delay * factor, max_s)
