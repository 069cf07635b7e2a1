"""One study task on a worker: a fast-mode landing, summarised by the landing bench.

This module is what a Dask worker imports (by name, from the installed package), so
it stays small and imports the simulator only when a task runs.
"""

from __future__ import annotations

#: Row fields that depend on the machine, not on the task: left out when rows from
#: two executors are compared.
WALL_FIELDS = ("wall_s",)

#: glibc's mallopt parameters (malloc.h).
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
#: Large enough that a frame's arrays (about 1-10 MB) come from the heap.
_MMAP_THRESHOLD_BYTES = 64 * 2**20


def restore_malloc_thresholds() -> bool:
    """Undo what Dask's nanny does to glibc's allocator; True if it was applied.

    The nanny starts each worker with ``MALLOC_TRIM_THRESHOLD_=65536``. Setting that
    variable at all switches off glibc's dynamic mmap threshold, so every image-sized
    array is mmapped, page-faulted and unmapped again: measured, a landing took 15-16 s
    of CPU in such a worker against 9 s in a plain process. mallopt at run time puts
    large allocations back on the heap, on any cluster, whoever started its workers.
    """
    import ctypes
    import ctypes.util
    import sys

    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    ok_mmap = mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_BYTES) == 1
    ok_trim = mallopt(_M_TRIM_THRESHOLD, 2 * _MMAP_THRESHOLD_BYTES) == 1
    return ok_mmap and ok_trim


def warm_up() -> None:
    """Import the simulator and set one OpenCV thread: what a fresh worker's first task
    would otherwise spend, done once per worker when the executor starts."""
    import cv2

    import dynmarker.bench.landing  # noqa: F401
    import dynmarker.station.sim_fast  # noqa: F401

    cv2.setNumThreads(1)
    restore_malloc_thresholds()


def run_task(task: dict) -> dict:
    """The landing bench's summary of one landing (``task`` from ``study_grid.make_task``)."""
    import cv2

    from dynmarker.bench.landing import one_landing

    # One OpenCV thread per worker: the executor already keeps every core busy
    # (the landing bench's pool does the same).
    cv2.setNumThreads(1)
    restore_malloc_thresholds()  # again: a worker that joined after warm-up missed it
    return one_landing(
        task["scenario"],
        task["seed"],
        task["strategy"],
        timing=task["timing"],
        id_banks=task["id_banks"],
        attitude=task["attitude"],
        overrides=task["overrides"],
    )
