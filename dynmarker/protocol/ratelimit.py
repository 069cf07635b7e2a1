"""Token bucket for per-connection message rate limits. Pure: ``now`` is an argument."""

from __future__ import annotations


class TokenBucket:
    """``rate_per_s`` messages per second on average, bursts of up to ``burst``."""

    def __init__(self, rate_per_s: float, burst: float) -> None:
        if rate_per_s <= 0 or burst < 1:
            raise ValueError(f"need rate_per_s > 0 and burst >= 1, got {rate_per_s}, {burst}")
        self.rate_per_s = rate_per_s
        self.burst = burst
        self._tokens = burst
        self._t_last_s: float | None = None

    def allow(self, now: float, cost: float = 1.0) -> bool:
        """Take ``cost`` tokens if available at ``now``; False means over the limit."""
        if self._t_last_s is not None and now > self._t_last_s:
            self._tokens = min(self.burst, self._tokens + (now - self._t_last_s) * self.rate_per_s)
        if self._t_last_s is None or now > self._t_last_s:
            self._t_last_s = now
        if self._tokens >= cost:
            self._tokens -= cost
            return True
        return False
