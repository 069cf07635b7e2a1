"""``dynmarker-station print-marker``: a marker on paper at its true size.

    dynmarker-station print-marker                       # the static WhyCon of `run`
    dynmarker-station print-marker --marker aruco --dictionary DICT_APRILTAG_36h11
    dynmarker-station print-marker --spec '{"kind": "whycon", "outer_diameter_mm": 120,
        "inner_diameter_mm": 60}' --out ring --formats svg,png --dpi 600

Writes ``OUT.pdf``, ``OUT.svg`` and ``OUT.png``: the drawing (with its quiet
zone) at 1 mm = 1 mm, a 50 mm scale bar to check the print, and the spec as
text beside it (what ``run --display static`` looks for). Without ``--spec``
the marker is the one ``run --display static`` with the same ``--screen``,
``--marker`` and ``--dictionary`` expects. SVG is written by hand (exact mm
coordinates); PDF and PNG by matplotlib; the PNG carries its dpi.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PROG = "dynmarker-station print-marker"
MARGIN_MM = 10.0
TEXT_PT = 9.0
LINE_MM = TEXT_PT * 25.4 / 72.0 * 1.35
SCALE_BAR_MM = 50.0
PAGE_SIZES_MM = {"A4": (210.0, 297.0), "Letter": (215.9, 279.4)}


class PrintError(Exception):
    pass


@dataclass
class Page:
    """Everything in page millimetres, y down, origin at the top-left corner."""

    width_mm: float
    height_mm: float
    rects: list[tuple[float, float, float, float]] = field(default_factory=list)  # black x,y,w,h
    polygons: list[np.ndarray] = field(default_factory=list)  # black, each (k, 2)
    circles: list[tuple[float, float, float, int]] = field(default_factory=list)  # cx,cy,r,grey
    texts: list[tuple[float, float, str]] = field(default_factory=list)  # x, baseline y, text
    #: Where the drawing's centre is on the page (the marker frame origin), mm.
    marker_centre_mm: tuple[float, float] = (0.0, 0.0)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--spec",
        metavar="JSON|FILE",
        help="any marker spec as JSON (inline or a file); default: the static marker of"
        " `run --display static` for --screen/--marker/--dictionary",
    )
    p.add_argument("--screen", default="tablet", help="as for run --display static")
    p.add_argument("--marker", choices=("whycon", "aruco"), default="whycon")
    p.add_argument("--dictionary", default=None, metavar="NAME|FILE", help="as for run")
    p.add_argument("--out", default="marker", help="output path without extension")
    p.add_argument("--formats", default="pdf,svg,png", help="comma-separated: pdf, svg, png")
    p.add_argument("--dpi", type=int, default=300, help="PNG resolution (dots per inch)")


def run(args) -> int:
    try:
        spec = _spec_from_args(args)
        page = layout(spec)
        formats = [f.strip().lower() for f in args.formats.split(",") if f.strip()]
        bad = sorted(set(formats) - {"pdf", "svg", "png"})
        if bad or not formats:
            raise PrintError(f"--formats: unknown {', '.join(bad) or '(none)'}; use pdf,svg,png")
        if not 50 <= args.dpi <= 2400:
            raise PrintError(f"--dpi must be in 50..2400, got {args.dpi}")
        written = []
        for fmt in formats:
            path = Path(f"{args.out}.{fmt}")
            if fmt == "svg":
                path.write_text(to_svg(page), encoding="utf-8")
            else:
                write_matplotlib(page, path, dpi=args.dpi)
            written.append(str(path))
    except (PrintError, ValueError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    from dynmarker.station.run import describe_spec

    print(f"marker: {describe_spec(spec)}")
    print(f"page {page.width_mm:.0f} x {page.height_mm:.0f} mm; print at 100 % (no fit to page)")
    if not any(
        page.width_mm <= w and page.height_mm <= h or page.width_mm <= h and page.height_mm <= w
        for w, h in PAGE_SIZES_MM.values()
    ):
        print("note: larger than A4 and Letter; use a larger sheet or a plotter")
    for path in written:
        print(f"wrote {path}")
    return 0


def _spec_from_args(args):
    from pydantic import TypeAdapter, ValidationError

    from dynmarker.markers.specs import MarkerSpec

    if args.spec:
        text = args.spec
        if not text.lstrip().startswith("{"):
            try:
                text = Path(text).read_text(encoding="utf-8")
            except OSError as exc:
                raise PrintError(f"--spec {args.spec}: {exc.strerror or exc}") from None
        try:
            spec = TypeAdapter(MarkerSpec).validate_json(text)
        except ValidationError as exc:
            first = exc.errors()[0]
            where = ".".join(str(x) for x in first["loc"]) or "spec"
            raise PrintError(f"--spec: {where}: {first['msg']}") from None
        if spec.kind == "blank":
            raise PrintError("--spec: a blank spec has nothing to print")
        return spec
    return static_spec(args.screen, args.marker, args.dictionary)


def static_spec(screen_name: str, marker: str, dictionary: str | None):
    """The marker ``run --display static`` looks for with these options."""
    from dataclasses import replace

    from dynmarker.geometry.camera import preset
    from dynmarker.markers.screen_presets import screen_preset
    from dynmarker.station.pipeline import PipelineConfig, StationPipeline
    from dynmarker.station.run import RunError, pipeline_T_body_cam, resolve_dictionary
    from dynmarker.vehicles.landing_target import CameraMount

    screen = screen_preset(screen_name).geometry()
    ns = argparse.Namespace(dictionary=dictionary, display="static")
    try:
        name = resolve_dictionary(ns, None)
    except RunError as exc:
        raise PrintError(str(exc)) from None
    config = PipelineConfig(strategy="static_aruco" if marker == "aruco" else "static_whycon")
    if name is not None:
        config = replace(config, marker=replace(config.marker, aruco_dictionary=name))
    # The static marker depends on the screen only; the camera sets switch distances.
    pipe = StationPipeline(preset("640x480"), screen, pipeline_T_body_cam(CameraMount()), config)
    return pipe.start(0.0)[0].model_spec


# ------------------------------------------------------------------------ layout


def layout(spec) -> Page:
    """Marker at the top left, scale bar under it, the spec as text to the right or below."""
    w_mm, h_mm = spec.extent_mm()
    lines = _spec_lines(spec)
    text_w = 8 + max(len(s) for s in lines) * TEXT_PT * 25.4 / 72.0 * 0.55
    text_h = LINE_MM * len(lines)
    below = w_mm + text_w > 180.0  # keep it on one sheet's width where we can
    drawing_h = h_mm + 6 + LINE_MM * 2  # scale bar and its label
    if below:
        page_w = max(w_mm, text_w, SCALE_BAR_MM + 20) + 2 * MARGIN_MM
        page_h = drawing_h + 6 + text_h + 2 * MARGIN_MM
        tx, ty = MARGIN_MM, MARGIN_MM + drawing_h + 6
    else:
        page_w = w_mm + 8 + text_w + 2 * MARGIN_MM
        page_h = max(drawing_h, text_h) + 2 * MARGIN_MM
        tx, ty = MARGIN_MM + w_mm + 8, MARGIN_MM
    page = Page(math.ceil(page_w), math.ceil(page_h))  # whole millimetres: a tidy page
    cx, cy = MARGIN_MM + w_mm / 2, MARGIN_MM + h_mm / 2
    page.marker_centre_mm = (cx, cy)
    _draw_marker(page, spec, cx, cy)
    y_bar = MARGIN_MM + h_mm + 4
    page.rects.append((MARGIN_MM, y_bar, SCALE_BAR_MM, 1.5))
    page.texts.append((MARGIN_MM, y_bar + 1.5 + LINE_MM, f"{SCALE_BAR_MM:.0f} mm: measure it"))
    for i, line in enumerate(lines):
        page.texts.append((tx, ty + LINE_MM * (i + 1), line))
    return page


def _spec_lines(spec) -> list[str]:
    import textwrap

    from dynmarker.station.run import describe_spec

    body = json.dumps(spec.model_dump(mode="json"), separators=(", ", ": "))
    out = ["dynmarker marker, printed at true size (1:1)"]
    out += textwrap.wrap(describe_spec(spec), 60)
    out += ["", "spec (what the station looks for):"]
    out += textwrap.wrap(body, 60)
    out += ["", "print at 100 %, no fit-to-page; lay it flat"]
    return out


def _draw_marker(page: Page, spec, cx: float, cy: float) -> None:
    if spec.kind == "whycon":
        page.circles.append((cx, cy, spec.outer_diameter_mm / 2, 0))
        page.circles.append((cx, cy, spec.inner_diameter_mm / 2, 255))
        return
    from dynmarker.markers.render import aruco_bits, rotation_cos_sin

    c, s = rotation_cos_sin(spec.rotation_deg)
    R = np.array([[c, -s], [s, c]])
    for marker_id, corners in spec.marker_corners_board_mm().items():
        bits = aruco_bits(spec.dictionary, marker_id)
        n = bits.shape[0]
        cell = spec.marker_length_mm / n
        x0, y0 = corners[0]
        for r in range(n):
            for k in range(n):
                if bits[r, k]:
                    continue  # white: the paper
                quad = np.array(
                    [[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64
                ) * cell + np.array([x0 + k * cell, y0 + r * cell])
                page.polygons.append(quad @ R.T + np.array([cx, cy]))


# ------------------------------------------------------------------------ writers


def to_svg(page: Page) -> str:
    """SVG with width/height in mm and a viewBox in mm: 1 user unit = 1 mm."""
    from xml.sax.saxutils import escape

    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{page.width_mm:.3f}mm"'
        f' height="{page.height_mm:.3f}mm" viewBox="0 0 {page.width_mm:.4f}'
        f' {page.height_mm:.4f}" shape-rendering="crispEdges">',
        f'<rect x="0" y="0" width="{page.width_mm:.4f}" height="{page.height_mm:.4f}"'
        ' fill="#fff"/>',
    ]
    for x, y, w, h in page.rects:
        out.append(f'<rect x="{x:.4f}" y="{y:.4f}" width="{w:.4f}" height="{h:.4f}" fill="#000"/>')
    for cx, cy, r, grey in page.circles:
        fill = "#fff" if grey else "#000"
        out.append(f'<circle cx="{cx:.4f}" cy="{cy:.4f}" r="{r:.4f}" fill="{fill}"/>')
    if page.polygons:
        d = " ".join(
            "M" + " L".join(f"{x:.4f},{y:.4f}" for x, y in poly) + " Z" for poly in page.polygons
        )
        out.append(f'<path d="{d}" fill="#000"/>')
    size = TEXT_PT * 25.4 / 72.0
    for x, y, text in page.texts:
        out.append(
            f'<text x="{x:.3f}" y="{y:.3f}" font-family="monospace" font-size="{size:.3f}">'
            f"{escape(text)}</text>"
        )
    out.append("</svg>")
    return "\n".join(out) + "\n"


def write_matplotlib(page: Page, path: Path, *, dpi: int) -> None:
    """PDF or PNG at true size: the figure is the page, one axes unit is 1 mm."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon, Rectangle

    fig = Figure(figsize=(page.width_mm / 25.4, page.height_mm / 25.4), facecolor="white")
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, page.width_mm)
    ax.set_ylim(page.height_mm, 0)
    ax.set_axis_off()
    for x, y, w, h in page.rects:
        ax.add_patch(Rectangle((x, y), w, h, facecolor="black", edgecolor="none"))
    for cx, cy, r, grey in page.circles:
        colour = "white" if grey else "black"
        ax.add_patch(Circle((cx, cy), r, facecolor=colour, edgecolor="none"))
    for poly in page.polygons:
        ax.add_patch(Polygon(poly, closed=True, facecolor="black", edgecolor="none"))
    for x, y, text in page.texts:
        ax.text(x, y, text, fontsize=TEXT_PT, family="monospace", va="baseline")
    fig.savefig(path, dpi=dpi, facecolor="white")
