"""A study's figures: success rate against start height per strategy, and error CDFs.

``success_figure``: one line per strategy (and per value of any other key that
varies), success rate with its Wilson 95 % interval as error bars, against the
grid's start height (or, without one, its first numeric key that varies, or the
conditions in order). ``error_cdf_figure``: the final position error of every
landed run, pooled per strategy, as an empirical CDF with the success radius
marked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynmarker.bench.study_grid import pipeline_of

STRATEGY_COLOURS = {
    "dynamic": "tab:green",
    "static_aruco": "tab:orange",
    "static_whycon": "tab:blue",
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def x_key(grid: dict[str, list]) -> str | None:
    """The key the success figure puts on x (None: the conditions in order)."""
    if len(grid.get("start_height_m", [])) > 0:
        return "start_height_m"
    for k, values in grid.items():
        if len(values) > 1 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in values
        ):
            return k
    return None


def _series_name(entry: dict, varying: list[str]) -> str:
    strategy = pipeline_of(entry)["strategy"]
    rest = [f"{k}={entry[k]}" for k in varying if k != "strategy"]
    return ", ".join([strategy, *rest])


def success_figure(
    path: Path, table: list[dict], grid: dict[str, list], success_radius_m: float
) -> Path:
    plt = _plt()
    xk = x_key(grid)
    varying = [k for k, v in grid.items() if len(v) > 1 and k != xk]
    series: dict[str, list[tuple[float, dict]]] = {}
    for i, e in enumerate(table):
        x = float(e[xk]) if xk else float(i)
        series.setdefault(_series_name(e, varying), []).append((x, e))
    by_colour = all(k == "strategy" for k in varying)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    xs_all = sorted({x for pts in series.values() for x, _ in pts})
    step = min(np.diff(xs_all)) if len(xs_all) > 1 else 1.0
    for j, (name, pts) in enumerate(series.items()):
        pts = sorted((p for p in pts if p[1]["runs"]), key=lambda p: p[0])
        if not pts:
            continue
        # Side by side, so the error bars of series at one x do not hide each other.
        dx = (j - (len(series) - 1) / 2) * 0.06 * step
        x = np.array([p[0] for p in pts]) + dx
        rate = np.array([p[1]["success_rate"] for p in pts])
        lo = np.array([p[1]["success_ci95"][0] for p in pts])
        hi = np.array([p[1]["success_ci95"][1] for p in pts])
        # The strategy's colour when the strategy is all that varies; else matplotlib's cycle.
        colour = STRATEGY_COLOURS.get(pipeline_of(pts[0][1])["strategy"]) if by_colour else None
        ax.errorbar(
            x,
            100 * rate,
            yerr=[100 * (rate - lo), 100 * (hi - rate)],
            marker="o",
            capsize=4,
            color=colour,
            label=f"{name} ({_runs_label([p[1]['runs'] for p in pts])})",
        )
    if xk:
        ax.set_xlabel({"start_height_m": "start height [m]"}.get(xk, xk))
    else:
        ax.set_xticks(range(len(table)))
        ax.set_xticklabels([str(i + 1) for i in range(len(table))])
        ax.set_xlabel("condition (row of the table)")
    ax.set_ylabel(f"landed within {100 * success_radius_m:.0f} cm [%]")
    ax.set_ylim(-5, 105)
    ax.set_title("Success rate per strategy, Wilson 95 % intervals")
    return _finish(plt, fig, ax, path)


def _runs_label(runs: list[int]) -> str:
    lo, hi = min(runs), max(runs)
    return f"n={lo}" if lo == hi else f"n={lo}-{hi} per point"


def _finish(plt, fig, ax, path: Path) -> Path:
    """Grid, legend (or a note that nothing flew), written at the study's one dpi."""
    ax.grid(True, lw=0.3)
    _legend(ax)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def _legend(ax) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no run to show", transform=ax.transAxes, ha="center", color="0.4")


def error_cdf_figure(path: Path, rows: list[dict], success_radius_m: float) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    by_strategy: dict[str, list[dict]] = {}
    for r in rows:
        if "error" not in r:
            by_strategy.setdefault(r["strategy"], []).append(r)
    for st, rs in by_strategy.items():
        err_cm = np.sort([100 * r["final_error_m"] for r in rs if r["landed"]])
        if len(err_cm) == 0:
            continue
        # The CDF over all runs: the ones that never landed keep it below 1.
        frac = np.arange(1, len(err_cm) + 1) / len(rs)
        ax.step(
            np.concatenate([[0.0], err_cm]),
            np.concatenate([[0.0], frac]),
            where="post",
            color=STRATEGY_COLOURS.get(st),
            label=f"{st}: {len(err_cm)}/{len(rs)} landed",
        )
    ax.axvline(100 * success_radius_m, color="0.5", lw=0.8, ls="--")
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlabel("final position error [cm] (landed runs)")
    ax.set_ylabel("fraction of all runs")
    ax.set_ylim(0, 1.02)
    ax.set_title("Final error CDF per strategy (all conditions pooled)")
    return _finish(plt, fig, ax, path)
