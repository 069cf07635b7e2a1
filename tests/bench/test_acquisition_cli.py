"""The perception bench's acquisition options: bad input is a clear error."""

import argparse

from dynmarker.bench import perception


def _args(**kw):
    p = argparse.ArgumentParser()
    perception.add_arguments(p)
    argv = ["--only", "acquisition"]
    for k, v in kw.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return p.parse_args(argv)


def test_unknown_rig_and_bad_counts_are_refused(capsys):
    assert perception.run(_args(rigs="default,moon")) == 2
    assert "moon" in capsys.readouterr().out
    assert perception.run(_args(acq_trials=0)) == 2
    assert perception.run(_args(false_fix_frames=0)) == 2
