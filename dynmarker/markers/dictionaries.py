"""Which ArUco dictionaries exist: OpenCV's predefined ones and custom ones from files.

Every predefined dictionary of ``cv2.aruco`` is listed with its bits per side
and number of ids (the bits themselves come from cv2 at render and detection
time): the 16 ``DICT_{4..7}X{4..7}_*``, ``DICT_ARUCO_ORIGINAL``,
``DICT_ARUCO_MIP_36h12`` and the AprilTag families 16h5, 25h9, 36h10, 36h11.

A custom dictionary (OpenCV's ``Dictionary.writeDictionary`` file, read by
:mod:`dynmarker.vision.dictionary_file`) is registered here under
``custom:<name>`` with its bits, so specs, the renderer and the detector all
accept the name. Registration is for the life of the process and a name can
never change its bits, so every cache keyed by name stays right.

Pure: no cv2, no file access.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: name -> (bits per side, number of ids). Specs, the controller and the web
#: routes read this; registering a custom dictionary adds to it.
ARUCO_DICTIONARIES: dict[str, tuple[int, int]] = {
    "DICT_4X4_50": (4, 50),
    "DICT_4X4_100": (4, 100),
    "DICT_4X4_250": (4, 250),
    "DICT_4X4_1000": (4, 1000),
    "DICT_5X5_50": (5, 50),
    "DICT_5X5_100": (5, 100),
    "DICT_5X5_250": (5, 250),
    "DICT_5X5_1000": (5, 1000),
    "DICT_6X6_50": (6, 50),
    "DICT_6X6_100": (6, 100),
    "DICT_6X6_250": (6, 250),
    "DICT_6X6_1000": (6, 1000),
    "DICT_7X7_50": (7, 50),
    "DICT_7X7_100": (7, 100),
    "DICT_7X7_250": (7, 250),
    "DICT_7X7_1000": (7, 1000),
    "DICT_ARUCO_ORIGINAL": (5, 1024),
    "DICT_ARUCO_MIP_36h12": (6, 250),
    "DICT_APRILTAG_16h5": (4, 30),
    "DICT_APRILTAG_25h9": (5, 35),
    "DICT_APRILTAG_36h10": (6, 2320),
    "DICT_APRILTAG_36h11": (6, 587),
}

#: The names cv2.aruco predefines (custom ones are added to ARUCO_DICTIONARIES only).
PREDEFINED: frozenset[str] = frozenset(ARUCO_DICTIONARIES)

CUSTOM_PREFIX = "custom:"


@dataclass(frozen=True, eq=False)
class CustomDictionary:
    """A dictionary from a file. ``bits``: shape (n_ids, size, size), 1 = white, no border."""

    name: str
    marker_size: int
    max_correction_bits: int
    bits: np.ndarray

    def __post_init__(self) -> None:
        b = np.asarray(self.bits, dtype=np.uint8)
        if b.ndim != 3 or b.shape[1:] != (self.marker_size, self.marker_size) or not b.shape[0]:
            raise ValueError(
                f"custom dictionary {self.name!r}: bits must have shape (n, {self.marker_size},"
                f" {self.marker_size}), got {b.shape}"
            )
        b = b.copy()
        b.setflags(write=False)
        object.__setattr__(self, "bits", b)

    @property
    def n_ids(self) -> int:
        return int(self.bits.shape[0])


_CUSTOM: dict[str, CustomDictionary] = {}


def canonical_name(name: str) -> str:
    """A predefined or registered name as the specs spell it (``DICT_APRILTAG_36H11`` too)."""
    if name in ARUCO_DICTIONARIES:
        return name
    by_upper = {n.upper(): n for n in ARUCO_DICTIONARIES}
    if name.upper() in by_upper:
        return by_upper[name.upper()]
    raise ValueError(
        f"unknown ArUco dictionary {name!r}; known: {', '.join(sorted(ARUCO_DICTIONARIES))},"
        " or a dictionary file (OpenCV's Dictionary.writeDictionary YAML/JSON/XML)"
    )


def register_custom(d: CustomDictionary) -> str:
    """Make ``d`` known by its name (``custom:...``); returns the name."""
    if not d.name.startswith(CUSTOM_PREFIX):
        raise ValueError(f"custom dictionary names start with {CUSTOM_PREFIX!r}, got {d.name!r}")
    old = _CUSTOM.get(d.name)
    if old is not None:
        if old.marker_size == d.marker_size and np.array_equal(old.bits, d.bits):
            return d.name
        raise ValueError(f"a different dictionary is already registered as {d.name!r}")
    _CUSTOM[d.name] = d
    ARUCO_DICTIONARIES[d.name] = (d.marker_size, d.n_ids)
    return d.name


def custom_dictionary(name: str) -> CustomDictionary | None:
    """The registered custom dictionary of that name, or None for a predefined one."""
    return _CUSTOM.get(name)
