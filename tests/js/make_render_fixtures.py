"""Write the renderer fixtures the node tests compare render.js against.

Run as ``python tests/js/make_render_fixtures.py OUT_DIR``. The images come
from dynmarker.markers.render at test time (nothing rendered is committed),
and so do the ArUco bits, from cv2.aruco through aruco_bits.
"""

from __future__ import annotations

import base64
import json
import sys
from pathlib import Path

import numpy as np
from pydantic import TypeAdapter

from dynmarker.markers.render import SpecDoesNotFitError, aruco_bits, render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ARUCO_DICTIONARIES, MarkerSpec

_SPEC = TypeAdapter(MarkerSpec)


def _fixed_cases() -> list[tuple[str, dict, tuple[int, int, float]]]:
    board = {"kind": "aruco_board", "dictionary": "DICT_4X4_50", "ids": [3], "marker_length_mm": 30}
    grid = {
        "kind": "aruco_board",
        "dictionary": "DICT_5X5_100",
        "ids": [1, 7, 12, 40, 41, 99],
        "cols": 3,
        "rows": 2,
        "marker_length_mm": 12.5,
        "separation_mm": 2.5,
    }
    cases = [
        ("blank", {"kind": "blank"}, (64, 48, 2.0)),
        (
            "whycon",
            {"kind": "whycon", "outer_diameter_mm": 40, "inner_diameter_mm": 20},
            (320, 240, 4.0),
        ),
        (
            "whycon_offset_odd_screen",
            {
                "kind": "whycon",
                "outer_diameter_mm": 33.3,
                "inner_diameter_mm": 11.1,
                "center_offset_mm": [-7.25, 3.5],
            },
            (317, 241, 3.7795),
        ),
        (
            "whycon_small_ppmm",
            {"kind": "whycon", "outer_diameter_mm": 60, "inner_diameter_mm": 30},
            (200, 150, 1.3),
        ),
        # The beacon draws chip 0 (code "1...": the patch dark).
        (
            "beacon_offset",
            {
                "kind": "beacon",
                "width_mm": 40.5,
                "height_mm": 21.3,
                "center_offset_mm": [3.3, -2.1],
            },
            (317, 241, 3.7795),
        ),
        (
            "beacon_light_first",
            {"kind": "beacon", "width_mm": 50, "height_mm": 30, "code": "0110"},
            (200, 150, 2.0),
        ),
        ("board_1x1", board, (320, 240, 4.0)),
        ("grid_3x2", grid, (320, 240, 5.1)),
        ("grid_3x2_offset", dict(grid, center_offset_mm=[4.0, -3.0]), (400, 300, 5.0)),
        ("dict_6x6", dict(board, dictionary="DICT_6X6_250", ids=[249]), (300, 300, 3.3)),
        ("dict_7x7", dict(board, dictionary="DICT_7X7_1000", ids=[999]), (300, 300, 3.3)),
    ]
    for deg in (90, -90, 180, 270, -360, 30, 45, -17.3, 123.456):
        cases.append((f"grid_rot_{deg}", dict(grid, rotation_deg=deg), (360, 360, 4.0)))
    return cases


def _random_cases(n: int, seed: int) -> list[tuple[str, dict, tuple[int, int, float]]]:
    rng = np.random.default_rng(seed)
    out = []
    names = sorted(ARUCO_DICTIONARIES)
    while len(out) < n:
        w, h = int(rng.integers(40, 260)), int(rng.integers(40, 260))
        ppmm = float(rng.uniform(1.0, 8.0))
        sw = w / ppmm
        off = [float(rng.normal(0, sw / 10)), float(rng.normal(0, sw / 10))]
        if rng.random() < 0.4:
            outer = float(rng.uniform(3, sw))
            spec = {
                "kind": "whycon",
                "outer_diameter_mm": outer,
                "inner_diameter_mm": float(rng.uniform(0.1, 0.95)) * outer,
                "center_offset_mm": off,
            }
        else:
            d = names[int(rng.integers(len(names)))]
            cols, rows = int(rng.integers(1, 4)), int(rng.integers(1, 4))
            ids = rng.choice(ARUCO_DICTIONARIES[d][1], size=cols * rows, replace=False)
            rot = float(rng.choice([0.0, 90.0, -180.0, float(rng.uniform(-360, 360))]))
            spec = {
                "kind": "aruco_board",
                "dictionary": d,
                "ids": [int(i) for i in ids],
                "cols": cols,
                "rows": rows,
                "marker_length_mm": float(rng.uniform(2, sw / max(cols, rows))),
                "separation_mm": float(rng.uniform(0, 3)),
                "rotation_deg": rot,
                "center_offset_mm": off,
            }
        out.append((f"random_{len(out)}", spec, (w, h, ppmm)))
    return out


def build(out_dir: Path, n_random: int = 60, seed: int = 20261214) -> Path:
    cases = []
    dicts: dict[str, set[int]] = {}
    for name, spec_dict, (w, h, ppmm) in _fixed_cases() + _random_cases(n_random, seed):
        spec = _SPEC.validate_python(spec_dict)
        screen = ScreenGeometry(width_px=w, height_px=h, px_per_mm=ppmm)
        try:
            img = render(spec, screen)
            expected = {"image_b64": base64.b64encode(img.tobytes()).decode("ascii")}
        except SpecDoesNotFitError:
            expected = {"does_not_fit": True}
        cases.append(
            {
                "name": name,
                "spec": spec.model_dump(mode="json"),
                "screen": screen.model_dump(),
                **expected,
            }
        )
        if spec_dict["kind"] == "aruco_board":
            dicts.setdefault(spec.dictionary, set()).update(spec.ids)
    tables = {
        d: {
            "cells": ARUCO_DICTIONARIES[d][0] + 2,
            "markers": {str(i): "".join(map(str, aruco_bits(d, i).ravel())) for i in sorted(ids)},
        }
        for d, ids in dicts.items()
    }
    path = out_dir / "render_cases.json"
    path.write_text(json.dumps({"cases": cases, "tables": tables}))
    return path


if __name__ == "__main__":
    print(build(Path(sys.argv[1])))
