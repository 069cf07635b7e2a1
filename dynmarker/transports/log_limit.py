"""Per-peer limits on log lines, so a flood of bad frames cannot flood the logs.

Every refused frame is counted by its session (``n_violations``,
``n_rate_limited``); only a few per second per peer become log lines, and
the next line that gets through says how many were left out. Pure: ``now``
is an argument.
"""

from __future__ import annotations

from collections import OrderedDict

from dynmarker.protocol.ratelimit import TokenBucket

#: Log lines per peer: a burst of this many, then this many per second.
LINES_PER_S = 5.0
LINES_BURST = 20.0
#: Peers remembered (the oldest are forgotten; a forgotten peer starts afresh).
MAX_PEERS = 4096


class PeerLogLimiter:
    """``admit(peer, now)``: None to drop the line, else how many were dropped before it."""

    def __init__(
        self, per_s: float = LINES_PER_S, burst: float = LINES_BURST, max_peers: int = MAX_PEERS
    ) -> None:
        self.per_s = per_s
        self.burst = burst
        self.max_peers = max_peers
        self._peers: OrderedDict[str, tuple[TokenBucket, int]] = OrderedDict()
        self.n_admitted = 0
        self.n_suppressed = 0

    def admit(self, peer: str | None, now: float) -> int | None:
        key = peer or "?"
        bucket, dropped = self._peers.pop(key, (None, 0))
        if bucket is None:
            bucket = TokenBucket(self.per_s, self.burst)
        if bucket.allow(now):
            self._peers[key] = (bucket, 0)
            self.n_admitted += 1
            result: int | None = dropped
        else:
            self._peers[key] = (bucket, dropped + 1)
            self.n_suppressed += 1
            result = None
        while len(self._peers) > self.max_peers:
            self._peers.popitem(last=False)
        return result

    def suppressed(self, peer: str | None) -> int:
        """Lines of ``peer`` dropped since its last admitted one."""
        return self._peers.get(peer or "?", (None, 0))[1]
