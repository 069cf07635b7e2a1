"""The search policy on the command line: shared by ``sim``, ``run`` and the landing bench.

No simulator here: ``run`` (the hardware path) takes the same options.
"""

from __future__ import annotations

import argparse
import math

SEARCH_POLICIES = ("strict", "fallback", "abort", "off")

POLICY_HELP = (
    "nothing seen for 8 s: climb and fly an expanding square; when it times out"
    " strict: search on, never land without the marker (ArduPilot PLND_STRICT=2);"
    " fallback: a normal landing where it is (PX4 required mode after PLD_SRCH_TOUT);"
    " abort: hold and give up; off: no search, hold"
)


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


def add_search_arguments(parser: argparse.ArgumentParser, default: str) -> None:
    parser.add_argument(
        "--search-policy", choices=SEARCH_POLICIES, default=default, help=POLICY_HELP
    )
    parser.add_argument(
        "--search-timeout-s", type=float, default=None, help="the search's timeout (40 s)"
    )
