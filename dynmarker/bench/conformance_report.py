"""The conformance kit's report: named checks, each passed or failed with a detail.

``{"checks": {name: {"passed": bool, "detail": ...}}, "passed": n, "total": n}``;
checks that could not be run against this peer are listed under ``"skipped"``
with the reason and are not counted (a skipped check is never a pass).
"""

from __future__ import annotations

import json
from typing import Any


class Report:
    """Checks in the order they were made."""

    def __init__(self) -> None:
        self.checks: dict[str, dict[str, Any]] = {}
        self.skipped: dict[str, str] = {}

    def check(self, name: str, passed: bool, detail: Any = "") -> bool:
        """Record check ``name`` (a second record of the same name keeps the first failure)."""
        old = self.checks.get(name)
        if old is not None and not old["passed"]:
            return False
        self.checks[name] = {"passed": bool(passed), "detail": detail}
        return bool(passed)

    def skip(self, name: str, why: str) -> None:
        if name not in self.checks:
            self.skipped[name] = why

    @property
    def n_passed(self) -> int:
        return sum(1 for c in self.checks.values() if c["passed"])

    @property
    def ok(self) -> bool:
        return bool(self.checks) and self.n_passed == len(self.checks)

    def failed(self) -> list[str]:
        return [name for name, c in self.checks.items() if not c["passed"]]

    def to_dict(self) -> dict:
        out: dict[str, Any] = {
            "checks": self.checks,
            "passed": self.n_passed,
            "total": len(self.checks),
        }
        if self.skipped:
            out["skipped"] = self.skipped
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, default=str)
