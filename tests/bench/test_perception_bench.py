"""The perception benchmark's own logic: minimum-size rule, rate sweep, plot."""

from __future__ import annotations

import argparse

from dynmarker.bench import perception
from dynmarker.geometry.camera import preset


def test_min_size_needs_every_larger_size_to_pass():
    rates = {8: 0.99, 10: 0.5, 12: 0.96, 14: 1.0, 20: 1.0}
    # 8 passes on its own, but 10 does not: the minimum is 12.
    assert perception.min_size(rates) == 12
    assert perception.min_size({10: 0.9, 20: 0.94}) is None
    assert perception.min_size({10: 0.95, 20: 1.0}) == 10


def test_rate_sweep_tells_large_from_tiny_aruco():
    bench = perception._bench("aruco_board", preset("640x480"))
    stats, best = bench.rates_by_size((8, 40), perception.CLEAN, frames=4, seed=0)
    assert {k: v.rate for k, v in stats.items()} == {8: 0.0, 40: 1.0}
    assert best == 40


def test_range_plot_is_written(tmp_path):
    curves = {
        "distances_m": [0.5, 1.0, 2.0],
        "aruco_board": {"rate": [1.0, 1.0, 0.5], "median_err_m": [0.001, 0.002, None]},
        "whycon": {"rate": [1.0, 1.0, 1.0], "median_err_m": [0.001, 0.003, 0.01]},
    }
    out = tmp_path / "docs" / "range.png"
    perception.plot_range(curves, str(out))
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_rejects_too_few_frames(capsys):
    parser = argparse.ArgumentParser()
    perception.add_arguments(parser)
    args = parser.parse_args(["--frames", "2"])
    assert perception.run(args) == 2
    assert "--frames" in capsys.readouterr().out
