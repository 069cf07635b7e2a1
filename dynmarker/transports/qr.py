"""The display URL as a QR code: printed in the terminal at start, served as /qr.svg."""

from __future__ import annotations

import io
import sys
from typing import TextIO

import segno


def qr_svg(url: str, scale: int = 8) -> str:
    """An SVG QR code of ``url`` (dark on white, with the standard quiet zone)."""
    if not url:
        raise ValueError("cannot make a QR code of an empty URL")
    buf = io.BytesIO()
    segno.make(url, error="m").save(buf, kind="svg", scale=scale, dark="#000", light="#fff")
    return buf.getvalue().decode("utf-8")


def qr_text(url: str) -> str:
    """The QR code of ``url`` drawn with Unicode half blocks, two modules per character."""
    if not url:
        raise ValueError("cannot make a QR code of an empty URL")
    qr = segno.make(url, error="m")
    matrix = [list(row) for row in qr.matrix]
    border = 2  # a narrower quiet zone than the standard 4 still scans from a terminal
    size = len(matrix) + 2 * border
    padded = [[0] * size for _ in range(border)]
    padded += [[0] * border + row + [0] * border for row in matrix]
    padded += [[0] * size for _ in range(border + 1)]  # +1: an even number of rows
    # Light modules as full blocks: right for the usual light-on-dark terminal.
    # (print_display_url uses explicit ANSI colours instead when it writes to a tty.)
    chars = {(0, 0): "\u2588", (0, 1): "\u2580", (1, 0): "\u2584", (1, 1): " "}
    lines = []
    for top, bottom in zip(padded[0::2], padded[1::2], strict=True):
        lines.append("".join(chars[(t, b)] for t, b in zip(top, bottom, strict=True)))
    return "\n".join(lines)


def print_display_url(url: str, file: TextIO | None = None, *, qr: bool = True) -> None:
    """Print where a tablet opens the display, with a QR code of the URL to scan."""
    out = file if file is not None else sys.stdout
    print(f"display: open {url} on the tablet or laptop that shows the marker", file=out)
    if qr:
        isatty = getattr(out, "isatty", None)
        if isatty is not None and isatty():
            segno.make(url, error="m").terminal(out, compact=True, border=2)
        else:
            print(qr_text(url), file=out)
    out.flush()
