import pytest

from dynmarker.control.id_banks import BankKey, IdBanks
from dynmarker.markers.specs import ArucoBoard, Blank, WhyCon


def test_aruco_banks_are_disjoint_and_cover_the_dictionary():
    banks = IdBanks("DICT_4X4_100", n_aruco_banks=3)
    assert banks.bank_size == 33
    sets = [set(banks.aruco_bank_ids(i)) for i in range(3)]
    assert all(len(s) == 33 for s in sets)
    assert not (sets[0] & sets[1]) and not (sets[1] & sets[2]) and not (sets[0] & sets[2])
    with pytest.raises(ValueError, match="outside"):
        banks.aruco_bank_ids(3)


def test_next_key_cycles_within_a_family():
    banks = IdBanks(n_aruco_banks=2)
    k0 = banks.next_key("aruco_board", None)
    k1 = banks.next_key("aruco_board", k0)
    assert (k0.index, k1.index, banks.next_key("aruco_board", k1).index) == (0, 1, 0)
    w0 = banks.next_key("whycon", k1)  # coming from another family: first class
    assert w0 == BankKey("whycon", 0)
    assert banks.next_key("whycon", w0) == BankKey("whycon", 1)


def test_detections_name_their_bank():
    banks = IdBanks("DICT_4X4_100", n_aruco_banks=2)
    assert banks.key_of_detection("aruco_board", [3, 7, 12]) == BankKey("aruco_board", 0)
    assert banks.key_of_detection("aruco_board", [50, 99]) == BankKey("aruco_board", 1)
    assert banks.key_of_detection("aruco_board", [3, 60]) is None  # straddles banks
    assert banks.key_of_detection("aruco_board", []) is None
    assert banks.key_of_detection("whycon", diameter_ratio=0.47) == BankKey("whycon", 0)
    assert banks.key_of_detection("whycon", diameter_ratio=0.58) == BankKey("whycon", 1)
    assert banks.key_of_detection("whycon", diameter_ratio=0.525) is None  # between classes
    assert banks.key_of_detection("whycon", diameter_ratio=None) is None
    with pytest.raises(ValueError, match="family"):
        banks.key_of_detection("qr")


def test_key_of_spec():
    banks = IdBanks("DICT_4X4_100", n_aruco_banks=2)
    board = ArucoBoard(dictionary="DICT_4X4_100", ids=(51, 52, 53), cols=3, marker_length_mm=20)
    assert banks.key_of_spec(board) == BankKey("aruco_board", 1)
    other_dict = ArucoBoard(dictionary="DICT_4X4_50", ids=(1,), marker_length_mm=20)
    assert banks.key_of_spec(other_dict) is None
    assert banks.key_of_spec(WhyCon(outer_diameter_mm=100, inner_diameter_mm=60)) == BankKey(
        "whycon", 1
    )
    assert banks.key_of_spec(Blank()) is None


def test_ratio_classes_must_not_overlap():
    with pytest.raises(ValueError, match="closer than"):
        IdBanks(whycon_ratios=(0.45, 0.5), ratio_tolerance=0.05)
