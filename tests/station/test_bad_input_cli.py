"""Bad options of ``dynmarker-station sim`` and ``dynmarker-bench faults``: a clear
one-line error and exit code 2, never a traceback."""

from __future__ import annotations

import pytest

from dynmarker.bench.cli import main as bench_main
from dynmarker.station.cli import station_main

SIM_BAD = [
    (["--screen", "giant"], "--screen"),
    (["--scenario", "nope"], "--scenario"),
    (["--camera", "99x99"], "--camera"),
    (["--mode", "slow"], "--mode"),
    (["--max-time-s", "abc"], "--max-time-s"),
    (["--max-time-s", "-3"], "--max-time-s must be > 0"),
    (["--max-time-s", "nan"], "--max-time-s"),
    (["--start-height-m", "inf"], "--start-height-m must be a finite number"),
    (["--start-height-m", "-1"], "--start-height-m must be > 0"),
    (["--hover-height-m", "1e9"], "--hover-height-m must be in"),
    (["--start-offset-m", "nan"], "--start-offset-m must be a finite number"),
    (["--start-offset-m=-0.5"], "--start-offset-m must be in"),
    (["--start-yaw-deg=-inf"], "--start-yaw-deg must be a finite number"),
    (["--seed", "1.5"], "--seed"),
    (["--port", "70000"], "--port must be in"),
    (["--token", "has space"], "--token"),
    (["--token", "a&b"], "--token"),
    (["--mode", "fast", "--display", "web"], "--display web needs --mode realtime"),
    (["--search-policy", "maybe"], "--search-policy"),
    (["--search-timeout-s", "-1"], "--search-timeout-s must be > 0"),
]


def _id(v):
    return " ".join(v) if isinstance(v, list) else "-"


def _run(main, argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out = capsys.readouterr()
    return code, out.err


@pytest.mark.parametrize(("argv", "expect"), SIM_BAD, ids=_id)
def test_sim_bad_option_is_a_clear_error(argv, expect, capsys, tmp_path):
    code, err = _run(station_main, ["sim", *argv, "--out", str(tmp_path / "run")], capsys)
    assert code == 2, err
    assert expect in err
    assert "Traceback" not in err
    assert not (tmp_path / "run").exists()  # nothing started


def test_sim_bad_token_in_the_environment(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("DYNMARKER_TOKEN", "bad token?")
    code, err = _run(station_main, ["sim", "--out", str(tmp_path / "r")], capsys)
    assert code == 2 and "DYNMARKER_TOKEN" in err


@pytest.mark.parametrize(
    ("argv", "expect"),
    [
        (["--faults", "meteor"], "unknown fault classes ['meteor']"),
        (["--faults", ","], "unknown fault classes"),
        (["--runs", "0"], "--runs must be >= 1"),
        (["--runs", "x"], "--runs"),
        (["--jobs", "0"], "--jobs must be >= 1"),
        (["--success-radius-m", "nan"], "--success-radius-m must be a finite number > 0"),
        (["--scenario", "nope"], "--scenario"),
    ],
    ids=_id,
)
def test_bench_faults_bad_option_is_a_clear_error(argv, expect, capsys):
    code, err = _run(bench_main, ["faults", *argv], capsys)
    assert code == 2, err
    assert expect in err
    assert "Traceback" not in err
