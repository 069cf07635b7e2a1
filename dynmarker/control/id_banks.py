"""Id banks: consecutive marker configs that a detection can tell apart by itself.

ArUco configs draw their ids from disjoint banks of one dictionary and
consecutive ArUco configs never share a bank, so the ids a detection reads say
which bank, and with the timeline's knowledge of which configs can still be on
screen, which config. WhyCon configs are told apart by their inner-to-outer
diameter ratio, which the WhyCon detector measures (``Detection.diameter_ratio``):
consecutive WhyCon configs alternate between ratios far enough apart that one
measurement cannot fall in two classes. Families themselves are distinct
(an ArUco detection never names a WhyCon config), so every change — ArUco to
ArUco, WhyCon to WhyCon, and across families — changes the bank key.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from dynmarker.markers.specs import ARUCO_DICTIONARIES, ArucoBoard, Blank, WhyCon

Family = Literal["whycon", "aruco_board"]


@dataclass(frozen=True, order=True)
class BankKey:
    """What a detection can name by itself: the family and the bank (or ratio class) index."""

    family: Family
    index: int


class IdBanks:
    """Partition of an ArUco dictionary into ``n_aruco_banks`` disjoint id banks,
    plus the WhyCon diameter-ratio classes.

    Bank i holds ids ``[i·bank_size, (i+1)·bank_size)``, with bank_size =
    number of dictionary ids // n_aruco_banks. ``whycon_ratios`` are the inner /
    outer diameter ratios WhyCon configs alternate between; a measured ratio
    belongs to a class when it is within ``ratio_tolerance`` of it.
    """

    def __init__(
        self,
        dictionary: str = "DICT_4X4_100",
        n_aruco_banks: int = 2,
        whycon_ratios: tuple[float, ...] = (0.45, 0.60),
        ratio_tolerance: float = 0.06,
    ) -> None:
        if dictionary not in ARUCO_DICTIONARIES:
            raise ValueError(f"unknown ArUco dictionary {dictionary!r}")
        n_ids = ARUCO_DICTIONARIES[dictionary][1]
        if not 1 <= n_aruco_banks <= n_ids:
            raise ValueError(f"n_aruco_banks must be in 1..{n_ids}, got {n_aruco_banks}")
        if not whycon_ratios or any(not 0.05 < r < 0.95 for r in whycon_ratios):
            raise ValueError(f"whycon_ratios must be in (0.05, 0.95), got {whycon_ratios}")
        if ratio_tolerance <= 0:
            raise ValueError(f"ratio_tolerance must be positive, got {ratio_tolerance}")
        ordered = sorted(whycon_ratios)
        for a, b in zip(ordered, ordered[1:], strict=False):
            if b - a <= 2 * ratio_tolerance:
                raise ValueError(
                    f"whycon_ratios {a} and {b} are closer than 2 × ratio_tolerance "
                    f"({2 * ratio_tolerance}): a measurement could fall in both"
                )
        self.dictionary = dictionary
        self.n_aruco_banks = n_aruco_banks
        self.bank_size = n_ids // n_aruco_banks
        self.whycon_ratios = tuple(float(r) for r in whycon_ratios)
        self.ratio_tolerance = float(ratio_tolerance)

    # -- allocation -----------------------------------------------------------------

    def aruco_bank_ids(self, index: int) -> tuple[int, ...]:
        """The ids of ArUco bank ``index``."""
        if not 0 <= index < self.n_aruco_banks:
            raise ValueError(f"ArUco bank index {index} outside 0..{self.n_aruco_banks - 1}")
        start = index * self.bank_size
        return tuple(range(start, start + self.bank_size))

    def whycon_ratio(self, key: BankKey) -> float:
        """The inner/outer diameter ratio of a WhyCon bank key."""
        if key.family != "whycon" or not 0 <= key.index < len(self.whycon_ratios):
            raise ValueError(f"{key} is not a WhyCon ratio class of these banks")
        return self.whycon_ratios[key.index]

    def next_key(self, family: Family, previous: BankKey | None) -> BankKey:
        """The bank for a new config of ``family`` following a config of bank ``previous``.

        Cycles through the family's banks, so two consecutive configs of one
        family never share a bank; the first config of a family gets bank 0.
        """
        n = self.n_aruco_banks if family == "aruco_board" else len(self.whycon_ratios)
        if previous is None or previous.family != family:
            return BankKey(family, 0)
        return BankKey(family, (previous.index + 1) % n)

    # -- identification -------------------------------------------------------------

    def key_of_spec(self, spec: WhyCon | ArucoBoard | Blank) -> BankKey | None:
        """The bank key a detection of ``spec`` would name, or None (blank, or ids
        that straddle banks, or a ratio in no class)."""
        if isinstance(spec, ArucoBoard):
            if spec.dictionary != self.dictionary:
                return None
            return self.key_of_detection("aruco_board", marker_ids=spec.ids)
        if isinstance(spec, WhyCon):
            return self.key_of_detection("whycon", diameter_ratio=spec.diameter_ratio)
        return None

    def key_of_detection(
        self,
        family: str,
        marker_ids: Iterable[int] = (),
        diameter_ratio: float | None = None,
    ) -> BankKey | None:
        """The bank key a detection names: pass ``Detection.family`` and
        ``Detection.markers_used`` (ArUco) or ``Detection.diameter_ratio`` (WhyCon).

        Returns None when the detection names no bank unambiguously: no ids,
        ids from more than one bank or outside the dictionary, a ratio outside
        every class. (A detection naming nothing must not be paired by bank.)
        """
        if family == "aruco_board":
            ids = {int(i) for i in marker_ids}
            if not ids:
                return None
            banks = {i // self.bank_size for i in ids}
            if len(banks) != 1:
                return None
            (bank,) = banks
            if bank >= self.n_aruco_banks or min(ids) < 0:
                return None
            return BankKey("aruco_board", bank)
        if family == "whycon":
            if diameter_ratio is None:
                return None
            hits = [
                k
                for k, r in enumerate(self.whycon_ratios)
                if abs(diameter_ratio - r) <= self.ratio_tolerance
            ]
            return BankKey("whycon", hits[0]) if len(hits) == 1 else None
        raise ValueError(f"unknown marker family {family!r}")
