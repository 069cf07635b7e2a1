"""The landing figure, like the paper's Fig. 'A successful landing using a dynamic marker'.

x, y, z of the vehicle relative to the screen centre (world frame, metres)
and its yaw error (degrees) against time, with the marker family on screen
shaded behind every panel. Estimates from the poses used for control are
drawn as dots over the ground-truth lines.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FAMILY_COLOURS = {"whycon": "#cfe2f3", "aruco_board": "#fce5cd", "blank": "#eeeeee"}
FAMILY_LABELS = {"whycon": "WhyCon", "aruco_board": "ArUco board", "blank": "blank"}


def _spans(t_s: np.ndarray, labels: Sequence[str | None]) -> list[tuple[float, float, str]]:
    spans: list[tuple[float, float, str]] = []
    start = 0
    for i in range(1, len(labels) + 1):
        if i == len(labels) or labels[i] != labels[start]:
            if labels[start] is not None:
                end = t_s[i] if i < len(labels) else t_s[-1]
                spans.append((float(t_s[start]), float(end), str(labels[start])))
            start = i
    return spans


def landing_figure(
    path: str | Path,
    t_s: Sequence[float],
    p_world_m: np.ndarray,
    yaw_error_deg: Sequence[float],
    family_on_screen: Sequence[str | None],
    est_t_s: Sequence[float] = (),
    est_p_world_m: np.ndarray | None = None,
    est_yaw_error_deg: Sequence[float | None] = (),
    title: str = "simulated landing with a dynamic marker",
) -> Path:
    """Write the figure as PNG. ``p_world_m``: shape (N, 3) relative to the screen centre."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    t = np.asarray(t_s, dtype=float)
    p = np.asarray(p_world_m, dtype=float).reshape(-1, 3)
    if len(t) != len(p) or len(t) != len(yaw_error_deg) or len(t) != len(family_on_screen):
        raise ValueError(
            f"t_s ({len(t)}), p_world_m ({len(p)}), yaw_error_deg ({len(yaw_error_deg)}) and "
            f"family_on_screen ({len(family_on_screen)}) must have the same length"
        )
    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    series = [
        (p[:, 0], "x [m]"),
        (p[:, 1], "y [m]"),
        (p[:, 2], "z [m]"),
        (np.asarray(yaw_error_deg, dtype=float), "yaw error [deg]"),
    ]
    spans = _spans(t, list(family_on_screen)) if len(t) else []
    est_t = np.asarray(est_t_s, dtype=float)
    est = None
    if est_p_world_m is not None and len(est_t):
        est = np.asarray(est_p_world_m, dtype=float).reshape(-1, 3)
    for k, (ax, (y, label)) in enumerate(zip(axes, series, strict=True)):
        for a, b, fam in spans:
            ax.axvspan(a, b, color=FAMILY_COLOURS.get(fam, "#eeeeee"), lw=0)
        ax.plot(t, y, color="k", lw=1.2, label="ground truth")
        if k < 3 and est is not None:
            ax.plot(est_t, est[:, k], ".", ms=2, color="tab:red", label="estimate")
        if k == 3 and len(est_yaw_error_deg):
            ey = np.array([np.nan if v is None else v for v in est_yaw_error_deg], dtype=float)
            ax.plot(est_t, ey, ".", ms=2, color="tab:red", label="estimate")
        ax.axhline(0.0, color="0.5", lw=0.5)
        ax.set_ylabel(label)
        ax.grid(True, lw=0.3)
    axes[-1].set_xlabel("time [s]")
    handles = [
        Patch(color=FAMILY_COLOURS[f], label=FAMILY_LABELS[f])
        for f in ("whycon", "aruco_board")
        if any(s[2] == f for s in spans)
    ]
    handles += axes[0].get_legend_handles_labels()[0]
    axes[0].legend(handles=handles, loc="upper right", fontsize=8, ncol=2)
    axes[0].set_title(title)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# --- the demo's comparison: three strategies from one start (``station/demo.py``) ---


@dataclass(frozen=True)
class HeightTrack:
    """One landing's height (and yaw error) against time, for the comparison figure.

    ``t_s``, ``z_m``: shape (N,), ground truth (time from the run's start, height of
    the body above the screen). ``yaw_error_deg``: shape (N,) or empty (no yaw panel
    line). ``family_on_screen``: shape (N,) or empty; when given, those spans are
    shaded (the dynamic marker's family changes). ``note``: the outcome, put in the
    legend beside the label.
    """

    label: str
    t_s: Sequence[float]
    z_m: Sequence[float]
    yaw_error_deg: Sequence[float] = ()
    family_on_screen: Sequence[str | None] = ()
    colour: str = "k"
    linestyle: str = "-"
    note: str = ""


def comparison_figure(tracks: Sequence[HeightTrack], title: str = "one start, three markers"):
    """Every track's height against time on one axes; returns the matplotlib Figure.

    ``fig.axes[0]`` holds exactly one line per track (the shading is patches);
    when any track has a yaw error, ``fig.axes[1]`` shows it below, one line per
    track that has one.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    if not tracks:
        raise ValueError("comparison_figure needs at least one track")
    for tr in tracks:
        n = len(tr.t_s)
        if len(tr.z_m) != n:
            raise ValueError(f"track {tr.label!r}: t_s ({n}) and z_m ({len(tr.z_m)}) must match")
        for name in ("yaw_error_deg", "family_on_screen"):
            m = len(getattr(tr, name))
            if m not in (0, n):
                raise ValueError(f"track {tr.label!r}: {name} has {m} entries for {n} samples")
    with_yaw = any(len(tr.yaw_error_deg) for tr in tracks)
    if with_yaw:
        fig, (ax, ax_yaw) = plt.subplots(
            2, 1, figsize=(8, 5.6), sharex=True, gridspec_kw={"height_ratios": [3, 1.3]}
        )
    else:
        fig, ax = plt.subplots(figsize=(8, 4.2))
        ax_yaw = None
    shaded: set[str] = set()
    shaded_by = ""
    for tr in tracks:
        t = np.asarray(tr.t_s, dtype=float)
        if len(tr.family_on_screen):
            shaded_by = shaded_by or tr.label
            for a, b, fam in _spans(t, list(tr.family_on_screen)):
                for axis in (ax, ax_yaw) if ax_yaw is not None else (ax,):
                    axis.axvspan(a, b, color=FAMILY_COLOURS.get(fam, "#eeeeee"), lw=0, zorder=0)
                shaded.add(fam)
    for tr in tracks:
        t = np.asarray(tr.t_s, dtype=float)
        label = f"{tr.label}: {tr.note}" if tr.note else tr.label
        style = {"color": tr.colour, "ls": tr.linestyle, "lw": 1.8, "zorder": 2}
        ax.plot(t, np.asarray(tr.z_m, dtype=float), label=label, **style)
        if ax_yaw is not None and len(tr.yaw_error_deg):
            ax_yaw.plot(t, np.asarray(tr.yaw_error_deg, dtype=float), **style)
    ax.set_ylabel("height above the screen [m]")
    ax.set_ylim(bottom=min(-0.05, ax.get_ylim()[0]))
    ax.grid(True, lw=0.3)
    handles = ax.get_legend_handles_labels()[0]
    handles += [
        Patch(color=FAMILY_COLOURS[f], label=f"{FAMILY_LABELS[f]} on screen ({shaded_by})")
        for f in ("whycon", "aruco_board")
        if f in shaded
    ]
    ax.legend(handles=handles, loc="lower left", fontsize=8)
    ax.set_title(title, fontsize=10)
    bottom = ax
    if ax_yaw is not None:
        ax_yaw.set_ylabel("yaw error [deg]")
        ax_yaw.grid(True, lw=0.3)
        bottom = ax_yaw
    bottom.set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def write_comparison_figure(
    path: str | Path, tracks: Sequence[HeightTrack], title: str = "one start, three markers"
) -> Path:
    """``comparison_figure`` written as PNG."""
    import matplotlib.pyplot as plt

    fig = comparison_figure(tracks, title)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
