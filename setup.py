"""Build step only (the metadata is in pyproject.toml): copy the top-level
``display_web/`` and ``protocol/`` into the built package as ``dynmarker/_shipped/``,
so a wheel serves the display page. The repository's copies stay the source of
truth; ``dynmarker.resources.data_path`` finds either."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent
SHIPPED_TREES = ("display_web", "protocol")


class BuildPyWithData(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return  # an editable install reads the source tree directly
        for name in SHIPPED_TREES:
            src = HERE / name
            if not src.is_dir():
                raise SystemExit(f"setup.py: {src} is missing; build from a full checkout")
            dst = Path(self.build_lib) / "dynmarker" / "_shipped" / name
            shutil.rmtree(dst, ignore_errors=True)
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", ".*"))


setup(cmdclass={"build_py": BuildPyWithData})
