"""One study task on a worker: a fast-mode landing, summarised by the landing bench.

This module is what a Dask worker imports (by name, from the installed package), so
it stays small and imports the simulator only when a task runs.
"""

from __future__ import annotations

#: Row fields that depend on the machine, not on the task: left out when rows from
#: two executors are compared.
WALL_FIELDS = ("wall_s",)


def warm_up() -> None:
    """Import the simulator and set one OpenCV thread: what a fresh worker's first task
    would otherwise spend, done once per worker when the executor starts."""
    import cv2

    import dynmarker.bench.landing  # noqa: F401
    import dynmarker.station.sim_fast  # noqa: F401

    cv2.setNumThreads(1)


def run_task(task: dict) -> dict:
    """The landing bench's summary of one landing (``task`` from ``study_grid.make_task``)."""
    import cv2

    from dynmarker.bench.landing import one_landing

    # One OpenCV thread per worker: the executor already keeps every core busy
    # (the landing bench's pool does the same).
    cv2.setNumThreads(1)
    return one_landing(
        task["scenario"],
        task["seed"],
        task["strategy"],
        timing=task["timing"],
        id_banks=task["id_banks"],
        attitude=task["attitude"],
        overrides=task["overrides"],
    )
