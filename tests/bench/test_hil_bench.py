"""``dynmarker-bench hil``: its aggregation and its refusals (the landings themselves
are flown end to end in tests/hil)."""

from __future__ import annotations

import argparse

from dynmarker.bench import hil


def _run(landed, err, lt=100, wall=20.0):
    return {
        "landed": landed,
        "final_error_cm": err,
        "mavlink": {"station_landing_targets_sent": lt},
        "wall_s": wall,
    }


def test_aggregate_counts_landings_within_5_cm():
    a = hil.aggregate([_run(True, 1.0), _run(True, 7.0, 50), _run(False, 30.0, 0)])
    assert a["runs"] == 3 and a["landed"] == 2 and a["within_5_cm"] == 1
    assert a["final_error_cm_mean"] == 4.0 and a["final_error_cm_max"] == 7.0
    assert a["landing_targets_sent_mean"] == 50.0


def _args(**kw):
    p = argparse.ArgumentParser()
    hil.add_arguments(p)
    ns = p.parse_args([])
    for k, v in kw.items():
        setattr(ns, k, v)
    return ns


def test_bad_arguments_exit_2(capsys):
    assert hil.run(_args(autopilots="inav")) == 2
    assert hil.run(_args(runs=0)) == 2
    assert hil.run(_args(scenario="moon")) == 2
    err = capsys.readouterr().err
    assert "inav" in err and "--runs" in err and "--scenario" in err
