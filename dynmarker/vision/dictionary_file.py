"""Read a custom ArUco dictionary in OpenCV's own file format.

``cv2.aruco.Dictionary.writeDictionary(fs)`` (OpenCV 4.7+ and 5) writes, in
YAML, JSON or XML::

    nmarkers: 3
    markersize: 4
    maxCorrectionBits: 3
    marker_0: "1011001011010110"     # markersize^2 bits, row-major, 1 = white
    marker_1: ...

optionally nested under one name (``writeDictionary(fs, "mydict")``). Older
OpenCV samples used the same keys. Every problem is a ValueError naming the
file and the key. cv2 is used only as a parser (FileStorage).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynmarker.markers.dictionaries import CUSTOM_PREFIX, CustomDictionary, register_custom


class DictionaryFileError(ValueError):
    def __init__(self, path: Path, message: str) -> None:
        super().__init__(f"{path}: {message}")


def looks_like_file(text: str) -> bool:
    """A --dictionary value naming a file rather than a predefined dictionary."""
    return text.lower().endswith((".yml", ".yaml", ".json", ".xml")) or "/" in text


def load_dictionary_file(path: str | Path) -> CustomDictionary:
    """Parse the file; the dictionary is named ``custom:<file stem>``."""
    import cv2  # FileStorage only: a parser, not a detection API

    p = Path(path)
    if not p.is_file():
        what = "is a directory" if p.is_dir() else "not found"
        raise DictionaryFileError(p, f"dictionary file {what}")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
        opened = fs.isOpened()
    except (cv2.error, SystemError):
        opened = False
    if not opened:
        raise DictionaryFileError(p, "not a readable OpenCV YAML/JSON/XML file")
    try:
        node = fs.root()
        if not node.isMap():
            raise DictionaryFileError(p, "expected a mapping with markersize and marker_0 ...")
        if node.getNode("markersize").empty():
            subs = [k for k in node.keys() if node.getNode(k).isMap()]
            if len(subs) == 1 and not node.getNode(subs[0]).getNode("markersize").empty():
                node = node.getNode(subs[0])  # writeDictionary(fs, name) nests it
            else:
                raise DictionaryFileError(p, "missing field 'markersize'")
        size = _int(node, p, "markersize", 2, 16)
        corr = 0
        if _has(node, "maxCorrectionBits"):
            corr = _int(node, p, "maxCorrectionBits", 0, size * size)
        keys = [k for k in node.keys() if k.startswith("marker_")]
        n = _int(node, p, "nmarkers", 1, 100_000) if _has(node, "nmarkers") else len(keys)
        bits = np.zeros((n, size, size), np.uint8)
        for i in range(n):
            key = f"marker_{i}"
            if not _has(node, key):
                raise DictionaryFileError(p, f"missing field {key!r} (nmarkers is {n})")
            item = node.getNode(key)
            text = item.string() if item.isString() else ""
            if len(text) != size * size or set(text) - {"0", "1"}:
                raise DictionaryFileError(
                    p, f"field {key!r} must be {size * size} characters of 0 and 1, got {text!r}"
                )
            bits[i] = np.frombuffer(text.encode("ascii"), np.uint8).reshape(size, size) - ord("0")
    finally:
        fs.release()
    d = CustomDictionary(CUSTOM_PREFIX + p.stem, size, corr, bits)
    try:
        register_custom(d)
    except ValueError as exc:
        raise DictionaryFileError(p, str(exc)) from None
    return d


def _has(node, key: str) -> bool:
    return not node.getNode(key).empty()


def _int(node, p: Path, key: str, lo: int, hi: int) -> int:
    item = node.getNode(key)
    if item.empty():
        raise DictionaryFileError(p, f"missing field {key!r}")
    if not (item.isInt() or item.isReal()) or item.real() != int(item.real()):
        raise DictionaryFileError(p, f"field {key!r} must be an integer")
    v = int(item.real())
    if not lo <= v <= hi:
        raise DictionaryFileError(p, f"field {key!r} must be in {lo}..{hi}, got {v}")
    return v
