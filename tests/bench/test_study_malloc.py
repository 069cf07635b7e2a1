"""Dask's nanny sets MALLOC_TRIM_THRESHOLD_, which makes glibc mmap every image-sized
array; the study's workers put the thresholds back (measured 1.6x on a landing)."""

import os
import subprocess
import sys

import pytest

from dynmarker.bench.study_task import restore_malloc_thresholds


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt is Linux-only")
def test_the_thresholds_are_restored_on_glibc():
    assert restore_malloc_thresholds() is True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt is Linux-only")
def test_it_applies_in_a_process_started_as_the_nanny_starts_workers():
    env = dict(os.environ, MALLOC_TRIM_THRESHOLD_="65536")
    code = (
        "from dynmarker.bench.study_task import restore_malloc_thresholds;"
        "print(restore_malloc_thresholds())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "True"
