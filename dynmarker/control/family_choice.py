"""Marker choice by expected accuracy: which family and size gives the best expected pose.

From the predicted apparent size of each candidate (``fx · size / distance``)
and each family's measured curve (``accuracy_table.json``, written by
``python -m dynmarker.bench.accuracy_table``; its command is stored in it):

    expected error = distance · (p · e + (1 − p) · MISS_COST)

with ``p`` the correct-fix rate and ``e`` the median position error relative
to the distance at that size (log-interpolated between measured sizes; below
the smallest measured size ``p`` = 0). A frame without a fix counts as an
error of ``MISS_COST`` times the distance: nothing known of where the marker is.
The beacon is a bearing: ``e`` = its measured pixel error / fx plus the error
of the reported height (``height_rel_err``), whenever its patch spans at least
``BEACON_MIN_PX`` pixels (its measured acquisition needs about 5).

Pure: the table is handed in or read once from the package data (no clock).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

MISS_COST = 1.0
BEACON_MIN_PX = 5.0


@dataclass(frozen=True)
class Candidate:
    """A marker the display could show: family and its size on screen, metres (WhyCon
    outer diameter, board marker side, beacon patch short side)."""

    family: str
    size_m: float


@dataclass(frozen=True)
class Choice:
    candidate: Candidate
    size_px: float
    expected_error_m: float


@lru_cache(maxsize=1)
def packaged_table() -> dict:
    text = resources.files("dynmarker.control").joinpath("accuracy_table.json").read_text()
    return json.loads(text)


def _curve_at(rows: list[dict], size_px: float) -> tuple[float, float]:
    """(rate, rel_err) at ``size_px``, log-interpolated; beyond the largest, the largest."""
    rows = sorted(rows, key=lambda r: r["size_px"])
    if size_px < rows[0]["size_px"]:
        return 0.0, 1.0
    for a, b in zip(rows, rows[1:], strict=False):
        if a["size_px"] <= size_px <= b["size_px"]:
            w = math.log(size_px / a["size_px"]) / math.log(b["size_px"] / a["size_px"])
            ea = a["rel_err_median"] if a["rel_err_median"] is not None else 1.0
            eb = b["rel_err_median"] if b["rel_err_median"] is not None else 1.0
            return a["rate"] + w * (b["rate"] - a["rate"]), ea + w * (eb - ea)
    last = rows[-1]
    e = last["rel_err_median"] if last["rel_err_median"] is not None else 1.0
    return last["rate"], e


def expected_error_m(
    cand: Candidate, distance_m: float, fx_px: float, table: dict, height_rel_err: float = 0.02
) -> tuple[float, float]:
    """(expected position error m, apparent size px) of one candidate at a distance."""
    if not (distance_m > 0 and fx_px > 0 and cand.size_m > 0):
        raise ValueError(f"need positive distance, fx and size; got {distance_m}, {fx_px}, {cand}")
    size_px = fx_px * cand.size_m / distance_m
    fams = table["families"]
    if cand.family == "beacon":
        px = fams["beacon"]["bearing_err_px_median"]
        if px is None or size_px < BEACON_MIN_PX:
            p, e = 0.0, 1.0
        else:
            p, e = 1.0, px / fx_px + height_rel_err
    elif cand.family in ("whycon", "aruco_board"):
        p, e = _curve_at(fams[cand.family], size_px)
    else:
        raise ValueError(f"unknown family {cand.family!r}")
    return distance_m * (p * e + (1.0 - p) * MISS_COST), size_px


def best_marker(
    candidates: list[Candidate], distance_m: float, fx_px: float, table: dict | None = None
) -> Choice:
    """The candidate with the smallest expected error (ties: the first given)."""
    if not candidates:
        raise ValueError("no candidates to choose from")
    table = table if table is not None else packaged_table()
    best = None
    for c in candidates:
        err, px = expected_error_m(c, distance_m, fx_px, table)
        if best is None or err < best.expected_error_m:
            best = Choice(c, px, err)
    return best
