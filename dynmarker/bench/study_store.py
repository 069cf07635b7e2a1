"""The study's results store in ``--out DIR``: what the study is, and one row per landing.

* ``DIR/study.json`` — the study's grid keys and every value and seed it has held.
* ``DIR/results.jsonl`` — one JSON row per finished task, appended, flushed and
  fsynced as soon as the task finishes: a study killed at any instant loses only
  the tasks that were running (and at most a half-written last line, which the
  next open drops so its task runs again).

A row's identity is (condition, seed); a task whose row is there is not run again.
A row with ``"error"`` records a task that raised: it is kept for the record and
its task runs again on the next invocation.

Compatibility (what may share a DIR): a study with the **same grid keys**, whatever
their values, seeds or success radius: a new value or more seeds only add tasks,
and each table reports the current grid's conditions and seeds only. A study over
other keys is refused, because its conditions are not the same landings (a key
left out means that option's default, not "any value").
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from pathlib import Path

from dynmarker.bench.study_grid import condition_key

FORMAT = 1
META = "study.json"
ROWS = "results.jsonl"


class StoreError(ValueError):
    """The DIR cannot hold this study (another study's keys, a corrupt file)."""


def row_key(row: dict) -> tuple[str, int]:
    return condition_key(row["condition"]), int(row["seed"])


class ResultsStore:
    def __init__(
        self, out_dir: Path, grid: dict[str, list], seeds: Iterable[int], read_only: bool = False
    ):
        """``read_only``: change nothing on disk (a study may be writing the DIR right now:
        its half-written last line is skipped, not cut)."""
        self.dir = Path(out_dir)
        self.meta_path = self.dir / META
        self.rows_path = self.dir / ROWS
        self.read_only = read_only
        if read_only and not self.meta_path.exists():
            raise StoreError(f"{self.dir} holds no study (no {META})")
        if not read_only:
            self.dir.mkdir(parents=True, exist_ok=True)
        self._check_and_write_meta(grid, list(seeds))
        self.rows: dict[tuple[str, int], dict] = {}
        self.dropped_partial_line = self._load()
        self._fh = None if read_only else open(self.rows_path, "a", encoding="utf-8")  # noqa: SIM115

    def _check_and_write_meta(self, grid: dict[str, list], seeds: list[int]) -> None:
        keys = sorted(grid)
        meta = {"format": FORMAT, "keys": keys, "grid": {k: list(v) for k, v in grid.items()}}
        meta["seeds"] = sorted(set(seeds))
        if self.meta_path.exists():
            try:
                old = json.loads(self.meta_path.read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise StoreError(f"{self.meta_path}: not a study file ({exc})") from None
            if old.get("format") != FORMAT:
                raise StoreError(
                    f"{self.meta_path}: study format {old.get('format')!r}, this is {FORMAT}"
                )
            if old.get("keys") != keys:
                raise StoreError(
                    f"{self.dir} holds a study over the keys {', '.join(old.get('keys', []))};"
                    f" this one is over {', '.join(keys)}. A DIR takes studies over the same"
                    " keys only (new values and seeds are fine): use another --out"
                )
            for k, values in old["grid"].items():
                meta["grid"][k] = list(values) + [v for v in grid[k] if v not in values]
            meta["seeds"] = sorted(set(old.get("seeds", [])) | set(seeds))
        if self.read_only:
            return
        tmp = self.meta_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(meta, indent=2) + "\n")
        os.replace(tmp, self.meta_path)

    def _load(self) -> bool:
        """Read the rows; drop a half-written last line (a kill mid-write). True if dropped."""
        if not self.rows_path.exists():
            return False
        data = self.rows_path.read_bytes()
        end = data.rfind(b"\n") + 1
        dropped = end < len(data)
        if dropped and not self.read_only:
            # Appending after the fragment would glue the next row onto it.
            with open(self.rows_path, "r+b") as fh:
                fh.truncate(end)
                fh.flush()
                os.fsync(fh.fileno())
        for n, line in enumerate(data[:end].splitlines(), 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                key = row_key(row)
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                raise StoreError(f"{self.rows_path}:{n}: not a study row ({exc})") from None
            # A finished row is never replaced by a later error row of the same task.
            if key not in self.rows or "error" in self.rows[key]:
                self.rows[key] = row
        return dropped

    def done(self, condition: dict, seed: int) -> bool:
        row = self.rows.get((condition_key(condition), seed))
        return row is not None and "error" not in row

    def append(self, row: dict) -> None:
        """Write one row and make it durable before returning."""
        if self._fh is None:
            raise StoreError(f"{self.dir} is open read-only")
        self._fh.write(json.dumps(_finite(row), allow_nan=False, default=_plain) + "\n")
        self._fh.flush()
        os.fsync(self._fh.fileno())
        key = row_key(row)
        if key not in self.rows or "error" in self.rows[key]:
            self.rows[key] = row

    def rows_for(self, conds: list[dict], seeds: Iterable[int]) -> list[dict]:
        """The stored rows of these conditions and seeds (errors included), in grid order."""
        seeds = list(seeds)
        out = []
        for c in conds:
            ck = condition_key(c)
            out += [self.rows[(ck, s)] for s in seeds if (ck, s) in self.rows]
        return out

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _finite(v):
    """NaN and infinities as null: JSON has no such numbers."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    return v


def _plain(v):
    import numpy as np

    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
        return None if isinstance(v, float) and not math.isfinite(v) else v
    raise TypeError(f"not JSON: {type(v).__name__}")
