"""Golden framebuffers: what PROTOCOL.md's pixel rule gives for a set of specs and screens.

    python -m dynmarker.bench.conformance_golden            # (re)write protocol/golden/
    python -m dynmarker.bench.conformance_golden --check    # exit 1 if it is stale

Writes ``protocol/golden/<name>.png`` (8-bit greyscale, one framebuffer pixel
per PNG pixel), ``protocol/golden/manifest.json`` (for each case: the spec
exactly as the station sends it, the screen of the hello, the sha256 of the
raw pixels row-major, the number of black pixels, or ``"fits": false`` for a
spec the display must refuse with ``spec_does_not_fit``) and
``protocol/golden/dictionaries/<DICT>.json`` (the tables of the dictionaries
the cases use, in the station's ``/aruco/<DICT>.json`` format). An outside
display draws each case and compares its pixels (or their sha256).

The PNGs are written by hand (zlib, filter 0) so they do not depend on an
image library's encoder; they are decoded the same way in the tests.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import struct
import sys
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dynmarker.markers.render import SpecDoesNotFitError, aruco_bits, check_fits, render
from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ARUCO_DICTIONARIES, ArucoBoard, Blank, MarkerSpec, WhyCon
from dynmarker.resources import data_path

GOLDEN_DIR = data_path("protocol", "golden")


@dataclass(frozen=True)
class GoldenCase:
    name: str
    what: str
    spec: MarkerSpec
    screen: ScreenGeometry


def _s(w: int, h: int, ppmm: float) -> ScreenGeometry:
    return ScreenGeometry(width_px=w, height_px=h, px_per_mm=ppmm)


def _board(**kw) -> ArucoBoard:
    return ArucoBoard(**kw)


#: Small screens (a few kB per PNG), each case chosen to pin one part of the rule.
CASES: tuple[GoldenCase, ...] = (
    GoldenCase("blank", "white everywhere", Blank(), _s(64, 48, 2.0)),
    GoldenCase(
        "whycon_centred",
        "ring about the screen centre",
        WhyCon(outer_diameter_mm=40.0, inner_diameter_mm=18.0),
        _s(128, 96, 2.0),
    ),
    GoldenCase(
        "whycon_edges_on_pixel_centres",
        "odd screen, 1 px/mm: pixel centres at exactly ri = 4 px (black: inclusive) and "
        "ro = 10 px (white: exclusive) from the centre",
        WhyCon(outer_diameter_mm=20.0, inner_diameter_mm=8.0),
        _s(33, 27, 1.0),
    ),
    GoldenCase(
        "whycon_offset_fractional_ppmm",
        "offset right and up, 3.7 px/mm",
        WhyCon(outer_diameter_mm=20.0, inner_diameter_mm=9.5, center_offset_mm=(6.5, -3.25)),
        _s(160, 120, 3.7),
    ),
    GoldenCase(
        "whycon_smallest_ppmm",
        "px_per_mm 0.5, the smallest allowed",
        WhyCon(outer_diameter_mm=60.0, inner_diameter_mm=30.0),
        _s(48, 40, 0.5),
    ),
    GoldenCase(
        "aruco_4x4_50_single",
        "one marker: 6 cells incl. the black border, cell = 3 px",
        _board(dictionary="DICT_4X4_50", ids=(7,), marker_length_mm=9.0),
        _s(40, 32, 2.0),
    ),
    GoldenCase(
        "aruco_4x4_100_grid_offset",
        "2x2 board, row-major ids, separation, offset",
        _board(
            dictionary="DICT_4X4_100",
            ids=(10, 11, 12, 13),
            cols=2,
            rows=2,
            marker_length_mm=12.0,
            separation_mm=3.0,
            center_offset_mm=(-4.0, 2.5),
        ),
        _s(128, 96, 2.5),
    ),
    GoldenCase(
        "aruco_5x5_100_rot90",
        "3x1 board turned +90 degrees: clockwise on screen",
        _board(
            dictionary="DICT_5X5_100",
            ids=(1, 2, 3),
            cols=3,
            rows=1,
            marker_length_mm=14.0,
            separation_mm=2.0,
            rotation_deg=90.0,
        ),
        _s(96, 160, 2.0),
    ),
    GoldenCase(
        "aruco_4x4_50_rot180",
        "2x1 board turned 180 degrees",
        _board(
            dictionary="DICT_4X4_50",
            ids=(0, 1),
            cols=2,
            rows=1,
            marker_length_mm=15.0,
            separation_mm=5.0,
            rotation_deg=180.0,
        ),
        _s(112, 64, 2.0),
    ),
    GoldenCase(
        "aruco_4x4_50_rot_minus90",
        "2x1 board turned -90 degrees (= 270)",
        _board(
            dictionary="DICT_4X4_50",
            ids=(2, 3),
            cols=2,
            rows=1,
            marker_length_mm=15.0,
            separation_mm=5.0,
            rotation_deg=-90.0,
        ),
        _s(64, 112, 2.0),
    ),
    GoldenCase(
        "aruco_6x6_250_rot30",
        "a rotation that is not a multiple of 90: library cos/sin",
        _board(
            dictionary="DICT_6X6_250",
            ids=(42, 43),
            cols=2,
            rows=1,
            marker_length_mm=16.0,
            separation_mm=2.0,
            rotation_deg=30.0,
        ),
        _s(128, 96, 2.0),
    ),
    GoldenCase(
        "aruco_apriltag_36h11_rot_minus12_5",
        "AprilTag 36h11, 3x2, -12.5 degrees, offset",
        _board(
            dictionary="DICT_APRILTAG_36h11",
            ids=(0, 5, 10, 15, 20, 586),
            cols=3,
            rows=2,
            marker_length_mm=10.0,
            separation_mm=1.5,
            rotation_deg=-12.5,
            center_offset_mm=(3.0, 1.0),
        ),
        _s(144, 112, 3.0),
    ),
    GoldenCase(
        "aruco_original_fractional",
        "DICT_ARUCO_ORIGINAL, 7 cells, cell edges between pixel centres (2.3 px/mm)",
        _board(dictionary="DICT_ARUCO_ORIGINAL", ids=(1023,), marker_length_mm=17.0),
        _s(64, 64, 2.3),
    ),
    # The fit rule (PROTOCOL.md 6.5): a display must refuse these with spec_does_not_fit.
    GoldenCase(
        "unfit_whycon_quiet_zone",
        "ring 40 mm fits a 44 mm screen only without its 10 % quiet zone (48 mm)",
        WhyCon(outer_diameter_mm=40.0, inner_diameter_mm=20.0),
        _s(88, 88, 2.0),
    ),
    GoldenCase(
        "unfit_aruco_offset",
        "board that fits centred, not 8 mm off centre (2|offset| counts)",
        _board(dictionary="DICT_4X4_50", ids=(3,), marker_length_mm=30.0, center_offset_mm=(8, 0)),
        _s(96, 96, 2.0),
    ),
    GoldenCase(
        "unfit_aruco_rotated_box",
        "board that fits unrotated, not turned 45 degrees (rotated bounding box)",
        _board(dictionary="DICT_4X4_50", ids=(4,), marker_length_mm=30.0, rotation_deg=45.0),
        _s(84, 84, 2.0),
    ),
    GoldenCase(
        "fits_aruco_exactly",
        "board with its one-cell quiet zone exactly the screen's size: fits",
        _board(dictionary="DICT_4X4_50", ids=(5,), marker_length_mm=30.0),
        _s(80, 80, 2.0),
    ),
)


def pixels_sha256(image: np.ndarray) -> str:
    """sha256 of the framebuffer's bytes, row-major, one byte (0 or 255) per pixel."""
    return hashlib.sha256(np.ascontiguousarray(image, dtype=np.uint8).tobytes()).hexdigest()


def encode_png(image: np.ndarray) -> bytes:
    """8-bit greyscale PNG, filter 0 on every row, zlib level 9."""
    h, w = image.shape
    raw = b"".join(b"\x00" + image[y].tobytes() for y in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw, 9))
        + chunk(b"IEND", b"")
    )


def decode_png(data: bytes) -> np.ndarray:
    """The inverse of encode_png (8-bit grey, filter 0 only): shape (H, W) uint8."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, idat, w, h = 8, b"", 0, 0
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        tag, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]
        pos += 12 + n
        if tag == b"IHDR":
            w, h, depth, colour = struct.unpack(">IIBB", body[:10])
            if (depth, colour) != (8, 0):
                raise ValueError(f"expected 8-bit greyscale, got depth {depth} colour {colour}")
        elif tag == b"IDAT":
            idat += body
    raw = np.frombuffer(zlib.decompress(idat), dtype=np.uint8).reshape(h, w + 1)
    if np.any(raw[:, 0] != 0):
        raise ValueError("only filter type 0 is supported")
    return raw[:, 1:].copy()


def dictionary_table(dictionary: str) -> dict:
    """A dictionary as the station serves it at /aruco/<DICT>.json."""
    bits, n_ids = ARUCO_DICTIONARIES[dictionary]
    markers = [
        "".join("1" if b else "0" for b in aruco_bits(dictionary, i).ravel()) for i in range(n_ids)
    ]
    return {"dictionary": dictionary, "bits": bits, "cells": bits + 2, "markers": markers}


def build() -> dict[str, bytes]:
    """Every file of protocol/golden/, relative path -> bytes."""
    files: dict[str, bytes] = {}
    cases = []
    dictionaries = {"DICT_4X4_50", "DICT_4X4_100"}  # the station's defaults
    for case in CASES:
        entry = {
            "name": case.name,
            "what": case.what,
            "spec": case.spec.model_dump(mode="json"),
            "screen": case.screen.model_dump(mode="json"),
        }
        try:
            check_fits(case.spec, case.screen)
        except SpecDoesNotFitError:
            entry["fits"] = False
            cases.append(entry)
            continue
        image = render(case.spec, case.screen)
        entry.update(
            fits=True,
            png=f"{case.name}.png",
            sha256=pixels_sha256(image),
            black_pixels=int(np.count_nonzero(image == 0)),
        )
        files[f"{case.name}.png"] = encode_png(image)
        if isinstance(case.spec, ArucoBoard):
            dictionaries.add(case.spec.dictionary)
        cases.append(entry)
    for name in sorted(dictionaries):
        text = json.dumps(dictionary_table(name), separators=(",", ":")) + "\n"
        files[f"dictionaries/{name}.json"] = text.encode("ascii")
    manifest = {
        "description": "Golden framebuffers of PROTOCOL.md section 6 (pixels) and 6.5 "
        "(fit). sha256 is of the raw pixels, row-major, one byte (0 or 255) each. "
        "Generated by `python -m dynmarker.bench.conformance_golden`; do not edit.",
        "protocol_version": 1,
        "cases": cases,
    }
    files["manifest.json"] = (json.dumps(manifest, indent=2) + "\n").encode("utf-8")
    return files


def load_manifest(golden_dir: Path = GOLDEN_DIR) -> dict:
    return json.loads((golden_dir / "manifest.json").read_text(encoding="utf-8"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 when the files are stale")
    parser.add_argument("--dir", type=Path, default=GOLDEN_DIR)
    args = parser.parse_args(argv)
    files = build()
    if args.check:
        stale = [
            rel
            for rel, data in files.items()
            if not (args.dir / rel).is_file() or (args.dir / rel).read_bytes() != data
        ]
        if stale:
            print(f"{args.dir} is stale ({', '.join(stale[:5])}): run "
                  "python -m dynmarker.bench.conformance_golden", file=sys.stderr)  # fmt: skip
            return 1
        return 0
    for rel, data in files.items():
        path = args.dir / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    print(f"wrote {len(files)} files to {args.dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
