"""A study's table: per condition, the landing bench's statistics and a Wilson 95 % interval.

The per-condition statistics are the landing bench's (:func:`dynmarker.bench.landing.aggregate`:
success within the radius, final error mean and p95 over the landed runs, yaw error,
time to land, wrong-model poses); the study adds the success count, its Wilson score
interval and the count of tasks that raised (``errors``, not among ``runs``).
"""

from __future__ import annotations

import csv
import io
import math

from dynmarker.bench.landing import aggregate

#: Two-sided 95 %: the standard normal's 0.975 quantile.
Z95 = 1.959963984540054
#: The table's columns after the condition's keys.
COLUMNS = (
    "runs",
    "successes",
    "success_rate",
    "success_ci95",
    "landed_rate",
    "final_error_m_mean",
    "final_error_m_p95",
    "yaw_error_deg_mean",
    "time_to_land_s_mean",
    "wrong_model_poses",
    "never_acquired_rate",
    "errors",
)


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (Wilson 1927); (0, 1) for n = 0."""
    if not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # At p = 0 or 1 the bound is exactly 0 or 1; rounding must not push it past.
    return (max(0.0, centre - half), min(1.0, centre + half))


def is_success(row: dict, success_radius_m: float) -> bool:
    return bool(row["landed"]) and row["final_error_m"] <= success_radius_m


def condition_table(conds: list[dict], rows: list[dict], success_radius_m: float) -> list[dict]:
    """One entry per condition: its keys, then COLUMNS. ``rows``: the stored rows."""
    from dynmarker.bench.study_grid import condition_key

    by_cond: dict[str, list[dict]] = {condition_key(c): [] for c in conds}
    for r in rows:
        by_cond.setdefault(condition_key(r["condition"]), []).append(r)
    table = []
    for c in conds:
        mine = by_cond[condition_key(c)]
        ok = sorted((r for r in mine if "error" not in r), key=lambda r: r["seed"])
        errors = sum("error" in r for r in mine)
        a = aggregate(ok, success_radius_m) if ok else {}
        k = sum(is_success(r, success_radius_m) for r in ok)
        lo, hi = wilson_interval(k, len(ok))
        entry = dict(c)
        entry.update(
            runs=len(ok),
            successes=k,
            success_rate=a.get("success_rate"),
            success_ci95=[round(lo, 4), round(hi, 4)],
            errors=errors,
        )
        for col in COLUMNS:
            entry.setdefault(col, a.get(col))
        table.append(entry)
    return table


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, list):
        return "[" + ", ".join(_cell(x) for x in v) + "]"
    return str(v)


def table_csv(table: list[dict], keys: list[str]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    cols = [*keys, *COLUMNS]
    head = ["success_ci95_lo" if c == "success_ci95" else c for c in cols]
    w.writerow([*head, "success_ci95_hi"])
    for e in table:
        row = []
        for c in cols:
            row.append(_cell(e[c][0]) if c == "success_ci95" else _cell(e.get(c)))
        row.append(_cell(e["success_ci95"][1]))
        w.writerow(row)
    return buf.getvalue()


def table_markdown(table: list[dict], keys: list[str]) -> str:
    head = [*keys, "runs", "success", "95 % CI", "error mean", "error p95", "yaw", "time"]
    head += ["wrong-model", "errors"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for e in table:
        lo, hi = e["success_ci95"]
        cells = [_cell(e[k]) for k in keys] + [
            str(e["runs"]),
            _pct(e["success_rate"]),
            f"{_pct(lo)}–{_pct(hi)}",
            _cm(e["final_error_m_mean"]),
            _cm(e["final_error_m_p95"]),
            "" if e["yaw_error_deg_mean"] is None else f"{e['yaw_error_deg_mean']:.1f}°",
            "" if e["time_to_land_s_mean"] is None else f"{e['time_to_land_s_mean']:.1f} s",
            _cell(e["wrong_model_poses"]),
            str(e["errors"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _pct(v) -> str:
    return "" if v is None else f"{100 * v:.0f} %"


def _cm(v) -> str:
    return "" if v is None else f"{100 * v:.1f} cm"
