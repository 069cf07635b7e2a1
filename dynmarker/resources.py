"""Where the files that are not Python live: the browser pages and the protocol spec.

The repository keeps them at its top level (``display_web/``, ``protocol/``: the
source of truth, see DESIGN.md). A wheel carries a copy inside the package
(``dynmarker/_shipped/``, made by ``setup.py``'s build step). This looks in the
package first, then in the source tree, so both an installed wheel and a checkout
(plain or editable install) find them. Paths only: nothing is read here.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent
#: The copy a built wheel carries.
SHIPPED_DIR = _PACKAGE_DIR / "_shipped"
#: The repository's top level, when running from a checkout.
SOURCE_TREE_DIR = _PACKAGE_DIR.parent
#: The top-level directories that ship inside the package.
SHIPPED_TREES = ("display_web", "protocol")


def data_path(*parts: str) -> Path:
    """``data_path("display_web")``, ``data_path("protocol", "schema", ...)``.

    The in-package copy if it exists, else the source tree's (which may not exist
    either: callers say what is missing).
    """
    if not parts or parts[0] not in SHIPPED_TREES:
        raise ValueError(f"data_path starts with one of {SHIPPED_TREES}, got {parts!r}")
    inside = SHIPPED_DIR.joinpath(*parts)
    if inside.exists():
        return inside
    return SOURCE_TREE_DIR.joinpath(*parts)
