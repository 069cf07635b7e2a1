"""A run folder: ``log.jsonl`` with one JSON object per line, plus the summary.

Every record has ``type`` and ``t_s`` (station time). The simulator writes a
``frame`` record per camera frame, a ``change`` record per marker change,
``event`` records for protocol events, and one ``summary`` at the end (also
written alone as ``summary.json``). numpy values are turned into lists.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from pathlib import Path
from typing import Any, TextIO

import numpy as np


def default_run_dir(root: str | Path = "runs") -> Path:
    """runs/<UTC timestamp>/, made unique with a suffix when it exists."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%d-%H%M%S")
    base = Path(root) / stamp
    path, n = base, 1
    while path.exists():
        path = base.with_name(f"{stamp}-{n}")
        n += 1
    return path


def to_jsonable(obj: Any) -> Any:
    """numpy arrays and scalars, tuples, dataclass-like dicts -> plain JSON values."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if hasattr(obj, "model_dump"):
        return to_jsonable(obj.model_dump(mode="json"))
    return obj


class RunLog:
    """Appends records to ``<dir>/log.jsonl``; ``close()`` flushes. ``dir`` None: memory only."""

    def __init__(self, run_dir: str | Path | None, keep_in_memory: bool = True) -> None:
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.records: list[dict] = []
        self._keep = keep_in_memory
        self._fh: TextIO | None = None
        if self.run_dir is not None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.run_dir / "log.jsonl", "w", encoding="utf-8")  # noqa: SIM115

    def write(self, record_type: str, t_s: float, **fields: Any) -> None:
        rec = {"type": record_type, "t_s": t_s, **to_jsonable(fields)}
        if self._keep:
            self.records.append(rec)
        if self._fh is not None:
            self._fh.write(json.dumps(rec, separators=(",", ":")) + "\n")

    def of_type(self, record_type: str) -> list[dict]:
        return [r for r in self.records if r["type"] == record_type]

    def write_summary(self, summary: dict) -> None:
        self.write("summary", summary.get("duration_s", 0.0), **summary)
        if self.run_dir is not None:
            (self.run_dir / "summary.json").write_text(
                json.dumps(to_jsonable(summary), indent=2) + "\n", encoding="utf-8"
            )

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_log(path: str | Path) -> list[dict]:
    """All records of a log.jsonl (a run folder or the file itself)."""
    p = Path(path)
    if p.is_dir():
        p = p / "log.jsonl"
    with open(p, encoding="utf-8") as fh:
        return [json.loads(line) for line in fh if line.strip()]
