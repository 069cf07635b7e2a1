"""dynmarker-bench study end to end: real landings (short ones) on local processes, on a real
Dask LocalCluster and through a real scheduler; the same rows on each; resumption after a
SIGKILL; failed tasks counted, stored and run again."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dynmarker.bench import study_grid
from dynmarker.bench.cli import main
from dynmarker.bench.study_task import WALL_FIELDS, run_task

# Short landings: 1 s of flight each, still the whole loop (render, detect, pair, fly).
GRID = ["--grid", "strategy=dynamic,static_aruco", "--grid", "max_time_s=1.0"]


def study(capsys, out: Path, *extra: str) -> tuple[int, dict]:
    capsys.readouterr()
    rc = main(["study", *GRID, "--runs", "2", "--out", str(out), "--json", *extra])
    return rc, json.loads(capsys.readouterr().out)


def rows_of(out: Path) -> dict:
    rows = {}
    for line in (out / "results.jsonl").read_text().splitlines():
        r = json.loads(line)
        key = (study_grid.condition_key(r["condition"]), r["seed"])
        assert key not in rows, f"two rows for {key}"
        rows[key] = r
    return rows


def numeric_part(row: dict) -> dict:
    return {k: v for k, v in row.items() if k not in WALL_FIELDS}


@pytest.fixture(scope="module")
def local_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    # capsys is per test: the module's study is read back from its summary.json.
    rc = main(["study", *GRID, "--runs", "2", "--out", str(out), "--jobs", "2", "--no-plot"])
    assert rc == 0
    return out, json.loads((out / "summary.json").read_text())


def test_local_processes_report_the_table_and_write_the_store(local_study):
    out, res = local_study
    assert res["tasks"] == 4 and res["tasks_skipped"] == 0 and res["tasks_run"] == 4
    assert res["executor"] == "local" and res["workers"] == 2
    assert [c["strategy"] for c in res["conditions"]] == ["dynamic", "static_aruco"]
    for c in res["conditions"]:
        assert c["max_time_s"] == 1.0 and c["runs"] == 2 and c["errors"] == 0
        lo, hi = c["success_ci95"]
        assert 0.0 <= lo <= c["success_rate"] <= hi <= 1.0
    rows = rows_of(out)
    assert len(rows) == 4
    # 1 s of flight from 2.5 m does not land: every run is counted, none a success.
    assert all(r["landed"] is False and r["sim_s"] <= 1.05 for r in rows.values())
    assert (out / "conditions.csv").read_text().count("\n") == 3
    assert "| dynamic | 1.0 | 2 |" in (out / "conditions.md").read_text()


def test_a_local_cluster_gives_the_same_rows_and_a_rerun_skips_them(local_study, capsys, tmp_path):
    local_out, _ = local_study
    rc, res = study(capsys, tmp_path, "--local-cluster", "2")
    assert rc == 0
    assert res["executor"] == "dask-local-cluster" and res["workers"] == 2
    assert res["tasks"] == 4 and res["tasks_skipped"] == 0
    local, cluster = rows_of(local_out), rows_of(tmp_path)
    assert local.keys() == cluster.keys()
    for key in local:
        assert numeric_part(cluster[key]) == numeric_part(local[key]), key
    assert Path(res["files"]["success_plot"]).stat().st_size > 10_000
    assert Path(res["files"]["error_cdf_plot"]).stat().st_size > 10_000

    rc, again = study(capsys, tmp_path, "--local-cluster", "2")
    assert rc == 0
    assert again["tasks_skipped"] == again["tasks"] == 4 and again["tasks_run"] == 0
    assert again["conditions"] == res["conditions"]
    assert again["startup_s"] == 0  # nothing to run: no cluster started
    assert len(rows_of(tmp_path)) == 4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_existing_scheduler_runs_the_tasks_and_counts_a_failed_one(capsys, tmp_path):
    import distributed  # a test dependency (pyproject's test extra): missing is a failure

    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        capsys.readouterr()
        # camera_fps=0: the simulator divides by it; the task raises on the worker.
        rc = main(
            [
                "study",
                "--grid",
                "camera_fps=0,30",
                "--grid",
                "max_time_s=1.0",
                "--runs",
                "1",
                "--out",
                str(tmp_path),
                "--scheduler",
                cluster.scheduler_address,
                "--json",
                "--no-plot",
            ]
        )
        res = json.loads(capsys.readouterr().out)
    assert rc == 1  # a task raised
    assert res["executor"] == "dask-scheduler" and res["workers"] == 1
    assert res["tasks"] == 2 and res["tasks_failed"] == 1
    bad, good = res["conditions"]
    assert (bad["camera_fps"], bad["errors"], bad["runs"]) == (0.0, 1, 0)
    assert (good["camera_fps"], good["errors"], good["runs"]) == (30.0, 0, 1)
    rows = rows_of(tmp_path)
    err = [r for r in rows.values() if "error" in r]
    assert len(err) == 1 and err[0]["error"].startswith("ZeroDivisionError")
    # The worker's row is the one this process computes for the same task.
    cond = {"camera_fps": 30.0, "max_time_s": 1.0}
    here = run_task(study_grid.make_task(cond, 0))
    there = rows[(study_grid.condition_key(cond), 0)]
    assert numeric_part({"condition": cond, **here}) == numeric_part(there)


def test_the_failed_task_runs_again_on_local_processes(capsys, tmp_path):
    argv = ["study", "--grid", "camera_fps=0", "--runs", "2", "--out", str(tmp_path)]
    for _ in range(2):
        capsys.readouterr()
        assert main([*argv, "--jobs", "2", "--json", "--no-plot"]) == 1
        res = json.loads(capsys.readouterr().out)
        # Not done: both seeds run (and fail) again.
        assert res["tasks_skipped"] == 0 and res["tasks_failed"] == 2
    lines = (tmp_path / "results.jsonl").read_text().splitlines()
    assert len(lines) == 4 and all("ZeroDivisionError" in json.loads(x)["error"] for x in lines)


def test_an_unreachable_scheduler_and_a_bad_address_get_clear_errors(capsys, tmp_path):
    argv = ["study", *GRID, "--runs", "1", "--out", str(tmp_path), "--connect-timeout-s", "2"]
    rc = main([*argv, "--scheduler", f"tcp://127.0.0.1:{_free_port()}"])
    err = capsys.readouterr().err
    assert rc == 1 and "cannot start on tcp://127.0.0.1:" in err and "Traceback" not in err
    assert main([*argv, "--scheduler", "127.0.0.1:8786"]) == 2
    assert "tcp://HOST:PORT" in capsys.readouterr().err
    assert main([*argv, "--local-cluster", "0"]) == 2
    assert ">= 1 worker" in capsys.readouterr().err


def test_a_different_grid_in_the_same_out_is_refused(capsys, tmp_path):
    (tmp_path / "study.json").write_text(
        json.dumps({"format": 1, "keys": ["screen"], "grid": {"screen": ["tablet"]}, "seeds": [0]})
    )
    assert main(["study", *GRID, "--runs", "1", "--out", str(tmp_path), "--jobs", "1"]) == 2
    assert "same keys only" in capsys.readouterr().err


def test_a_study_killed_mid_way_loses_only_its_running_tasks(capsys, tmp_path):
    argv = [sys.executable, "-m", "dynmarker.bench.cli", "study", *GRID, "--runs", "3"]
    argv += ["--out", str(tmp_path), "--jobs", "2", "--no-plot"]
    rows_path = tmp_path / "results.jsonl"
    proc = subprocess.Popen(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if rows_path.exists() and rows_path.read_bytes().count(b"\n") >= 2:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the study ended before it could be killed"
    finally:
        # The study and its pool workers: the process group this test started.
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    kept = rows_path.read_bytes().count(b"\n")
    assert 2 <= kept < 6
    capsys.readouterr()
    assert main(["study", *GRID, "--runs", "3", "--out", str(tmp_path), "--jobs", "2"]) == 0
    res = json.loads((tmp_path / "summary.json").read_text())
    assert res["tasks"] == 6
    assert res["tasks_skipped"] == kept and res["tasks_run"] == 6 - kept
    assert len(rows_of(tmp_path)) == 6
    assert [c["runs"] for c in res["conditions"]] == [3, 3]


def test_report_only_tabulates_the_store_and_runs_nothing(local_study, capsys):
    out, _ = local_study
    before = (out / "results.jsonl").read_bytes()
    capsys.readouterr()
    argv = ["study", *GRID, "--runs", "3", "--out", str(out), "--report-only", "--json"]
    assert main([*argv, "--no-plot"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert (res["tasks"], res["tasks_skipped"], res["tasks_missing"], res["tasks_run"]) == (
        6,
        4,
        2,
        0,
    )
    assert [c["runs"] for c in res["conditions"]] == [2, 2]
    assert (out / "results.jsonl").read_bytes() == before


@pytest.mark.parametrize(
    "extra, expect",
    [
        (["--runs", "0"], "--runs must be >= 1"),
        (["--first-seed", "-1"], "--first-seed must be >= 0"),
        (["--success-radius-m", "0"], "--success-radius-m must be in"),
        (["--connect-timeout-s", "0"], "--connect-timeout-s must be > 0"),
        (["--grid", "hover_height_m=99"], "hover-height-m must be in"),
        (["--grid", "screen=giant"], "bad value 'giant'"),
    ],
)
def test_bad_arguments_are_clear_errors(extra, expect, capsys, tmp_path):
    rc = main(["study", "--out", str(tmp_path / "s"), "--jobs", "1", *extra])
    err = capsys.readouterr().err
    assert rc == 2 and expect in err and "Traceback" not in err
    assert not (tmp_path / "s").exists()  # nothing written for a refused study


def test_the_local_cluster_workers_run_without_the_profiler_and_with_slow_monitors():
    # The settings must reach the spawned workers, not only this process: a worker
    # left with the 10 ms profiler competes with the landings for the cores.
    from dynmarker.bench.study_exec import QUIET_LOCAL_CLUSTER, DaskExecutor, _quiet_settings

    ex = DaskExecutor(local_cluster=1)
    ex.start()
    try:
        (on_worker,) = ex.client.run(_quiet_settings).values()
    finally:
        ex.close()
    assert on_worker == QUIET_LOCAL_CLUSTER
    assert on_worker["distributed.worker.profile.enabled"] is False
