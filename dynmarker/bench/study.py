"""``dynmarker-bench study``: a grid of conditions x seeds of fast-mode landings, resumable,
on local processes or a Dask cluster.

    dynmarker-bench study --grid start_height_m=2.5,6 --grid strategy=dynamic,static_aruco \\
        --runs 3 --local-cluster 2 --out runs/study --json

* **Grid** (``--grid KEY=V1,V2``, repeated): any ``sim`` option that says what is flown
  or any scenario field (``dynmarker.bench.study_grid``); every combination of the
  values is a condition, flown with the seeds ``--first-seed`` .. ``+ --runs - 1``.
  A task is the landing ``dynmarker-station sim --mode fast --seed S`` with the
  condition's flags flies, summarised by the landing bench (``one_landing``).
* **Executors**: local processes (``--jobs``, default the CPUs), an existing Dask
  scheduler (``--scheduler tcp://HOST:PORT``; its workers need only this package
  installed), or a ``distributed.LocalCluster`` of N single-threaded worker
  processes (``--local-cluster N``).
* **Resumable**: each landing is appended to ``--out DIR/results.jsonl`` and fsynced
  when it finishes; the same study again skips what is there, a killed one loses
  only its running tasks (``dynmarker.bench.study_store``, which also says which
  studies may share a DIR).
* **Results**: per condition the runs, success rate with a Wilson 95 % interval,
  final error mean and p95, yaw error, time to land, wrong-model poses, task errors;
  printed (``--json``: one JSON object) and written to DIR as ``summary.json``,
  ``conditions.csv``, ``conditions.md``, ``success_rate.png`` (against start height,
  per strategy) and ``error_cdf.png``.
* **Speed** in the JSON: ``startup_s`` (the executor), ``run_wall_s`` (first submit to
  last result), ``tasks_per_s`` and ``overhead_per_task_s`` = (run_wall_s x workers -
  the tasks' own wall times) / tasks run: what each task cost beyond its landing
  (scheduling, transfer, imports on a fresh worker, and idle workers at the end).

``--report-only`` runs nothing and tabulates what the store holds (``tasks_missing``:
the tasks without a row), e.g. while the study runs elsewhere.

Exit status: 0 when every task has a row, 1 when some task raised (its error is in
the store and the task runs again next time), 2 for a bad grid or DIR.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from dynmarker.bench import study_grid
from dynmarker.bench.study_exec import DaskExecutor, ExecutorError, LocalExecutor
from dynmarker.bench.study_progress import StudyProgress
from dynmarker.bench.study_stats import condition_table, is_success, table_csv, table_markdown
from dynmarker.bench.study_store import ResultsStore, StoreError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="a condition key and its values (repeat for more keys); keys: any sim option"
        " that says what is flown (start_height_m, strategy, screen, camera, timing, ...)"
        " or scenario field (video_latency_s, wind.gust_std_mps, ...)",
    )
    parser.add_argument("--runs", type=int, default=10, help="seeds per condition")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="the results store (a folder)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=int, default=None, help="local worker processes (CPUs)")
    where.add_argument(
        "--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask scheduler"
    )
    where.add_argument(
        "--local-cluster",
        type=int,
        default=None,
        metavar="N",
        help="start a Dask LocalCluster of N single-threaded worker processes",
    )
    parser.add_argument(
        "--connect-timeout-s",
        type=float,
        default=20.0,
        help="--scheduler: how long to wait for the scheduler and its first worker",
    )
    parser.add_argument("--success-radius-m", type=float, default=0.10)
    parser.add_argument("--no-plot", action="store_true", help="write no PNGs")
    parser.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: the table and plots of what the store holds (tasks_missing: the rest)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")


def _executor(args: argparse.Namespace):
    if args.scheduler is not None:
        return DaskExecutor(scheduler=args.scheduler, connect_timeout_s=args.connect_timeout_s)
    if args.local_cluster is not None:
        return DaskExecutor(local_cluster=args.local_cluster)
    return LocalExecutor(args.jobs if args.jobs is not None else (os.cpu_count() or 1))


def run(args: argparse.Namespace) -> int:
    try:
        if args.runs < 1:
            raise ValueError(f"--runs must be >= 1, got {args.runs}")
        if not args.connect_timeout_s > 0:
            raise ValueError(f"--connect-timeout-s must be > 0, got {args.connect_timeout_s}")
        if args.first_seed < 0:
            raise ValueError(f"--first-seed must be >= 0, got {args.first_seed}")
        if not 0 < args.success_radius_m < 10:
            raise ValueError(
                f"--success-radius-m must be in (0, 10) m, got {args.success_radius_m}"
            )
        grid = study_grid.parse_grid(args.grid)
        conds = study_grid.conditions(grid)
        seeds = range(args.first_seed, args.first_seed + args.runs)
        study_grid.check_conditions(conds, args.first_seed)
        executor = _executor(args)
        store = ResultsStore(args.out, grid, seeds, read_only=args.report_only)
    except (ValueError, StoreError) as exc:
        print(f"dynmarker-bench study: {exc}", file=sys.stderr)
        return 2
    with store:
        try:
            out = _run_study(args, grid, conds, seeds, executor, store)
        except ExecutorError as exc:
            print(f"dynmarker-bench study: {exc}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            print(
                f"dynmarker-bench study: interrupted; {len(store.rows)} rows are in"
                f" {store.rows_path}: the same command resumes, --report-only tabulates them",
                file=sys.stderr,
            )
            raise
    if args.json:
        print(json.dumps(out))
    else:
        print(Path(out["files"]["markdown"]).read_text(), end="")
        print(
            f"{out['tasks']} tasks ({out['tasks_skipped']} from the store, {out['tasks_failed']}"
            f" raised) on {out['workers']} {out['executor']} workers in {out['wall_s']} s;"
            f" results in {args.out}"
        )
    return 1 if out["tasks_failed"] else 0


def _run_study(args, grid, conds, seeds, executor, store: ResultsStore) -> dict:
    from dynmarker.bench.study_task import run_task

    t_start = time.perf_counter()
    load_start = _load_1m()
    where: dict[str, tuple[dict, int]] = {}
    items = []
    for c in conds:
        for s in seeds:
            if not store.done(c, s):
                tid = study_grid.task_id(c, s)
                where[tid] = (c, s)
                items.append((tid, study_grid.make_task(c, s)))
    total = len(conds) * len(seeds)
    skipped = total - len(items)
    missing = 0
    if args.report_only:
        items, missing = [], len(items)
    run_wall = startup = 0.0
    stats = {"task_wall_s": 0.0, "failed": 0}
    if items:
        t0 = time.perf_counter()
        executor.start()
        try:
            startup = time.perf_counter() - t0
            progress = StudyProgress(total, skipped, executor.workers)
            t1 = time.perf_counter()
            outcomes = executor.run(run_task, items)
            with progress.ticking():
                _collect(args, outcomes, where, store, progress, stats)
            run_wall = time.perf_counter() - t1
            progress.close()
        finally:
            executor.close()
    task_wall, failed = stats["task_wall_s"], stats["failed"]
    rows = store.rows_for(conds, seeds)

    table = condition_table(conds, rows, args.success_radius_m)
    keys = list(grid)
    files = _write_outputs(args, store.dir, grid, keys, table, rows)
    n_run = len(items)
    out = {
        "conditions": table,
        "keys": keys,
        "tasks": total,
        "tasks_skipped": skipped,
        "tasks_run": n_run,
        "tasks_missing": missing,
        "tasks_failed": failed,
        "runs": args.runs,
        "first_seed": args.first_seed,
        "success_radius_m": args.success_radius_m,
        "executor": executor.kind,
        "workers": executor.workers,
        "wall_s": round(time.perf_counter() - t_start, 2),
        "startup_s": round(startup, 3),
        "run_wall_s": round(run_wall, 3),
        "task_wall_s_sum": round(task_wall, 3),
        "tasks_per_s": round(n_run / run_wall, 4) if run_wall > 0 else None,
        "overhead_per_task_s": round((run_wall * executor.workers - task_wall) / n_run, 4)
        if n_run
        else None,
        # The machine's 1-minute load average before and after: the speed figures
        # depend on it (the rows do not).
        "load_average_1m": [load_start, _load_1m()],
        "out": str(store.dir),
        "files": files,
    }
    (store.dir / "summary.json").write_text(json.dumps(out, indent=2) + "\n")
    return out


def _collect(args, outcomes, where, store: ResultsStore, progress, stats: dict) -> None:
    """Store each finished task's row at once, and count it."""
    for tid, result, error in outcomes:
        c, s = where[tid]
        row = {"condition": c, "seed": s}
        if error is None:
            row.update(result)
            row["seed"] = s
            stats["task_wall_s"] += result["wall_s"]
        else:
            row["error"] = error
            stats["failed"] += 1
        store.append(row)
        progress.update(
            failed=error is None and not is_success(row, args.success_radius_m),
            error=error is not None,
        )


def _load_1m() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:  # not on every platform
        return None


def _write_outputs(args, out_dir: Path, grid, keys, table, rows) -> dict:
    files = {
        "rows": str(out_dir / "results.jsonl"),
        "csv": str(out_dir / "conditions.csv"),
        "markdown": str(out_dir / "conditions.md"),
    }
    Path(files["csv"]).write_text(table_csv(table, keys))
    Path(files["markdown"]).write_text(table_markdown(table, keys))
    if not args.no_plot:
        from dynmarker.bench.study_plot import error_cdf_figure, success_figure

        files["success_plot"] = str(
            success_figure(out_dir / "success_rate.png", table, grid, args.success_radius_m)
        )
        files["error_cdf_plot"] = str(
            error_cdf_figure(out_dir / "error_cdf.png", rows, args.success_radius_m)
        )
    return files
