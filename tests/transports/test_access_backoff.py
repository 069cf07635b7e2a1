import random

import pytest

from dynmarker.transports.access import (
    check_bind,
    is_loopback,
    make_token,
    origin_allowed,
    token_matches,
)
from dynmarker.transports.backoff import backoff


def take(it, n):
    return [next(it) for _ in range(n)]


def test_backoff_doubles_to_its_cap():
    assert take(backoff(0.1, 1.0), 6) == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.0, 1.0])


def test_backoff_jitter_stays_within_its_fraction_and_is_reproducible():
    a = take(backoff(1.0, 1.0, jitter=0.2, rng=random.Random(3)), 50)
    b = take(backoff(1.0, 1.0, jitter=0.2, rng=random.Random(3)), 50)
    assert a == b and all(0.8 <= d <= 1.2 for d in a) and len(set(a)) > 40


def test_backoff_refuses_nonsense():
    with pytest.raises(ValueError, match="initial_s"):
        next(backoff(0.0))


def test_tokens_are_random_and_compared_exactly():
    t = make_token()
    assert len(t) >= 20 and t != make_token()
    assert token_matches(t, t) and not token_matches(t[:-1], t) and not token_matches(None, t)


@pytest.mark.parametrize(
    ("host", "loop"),
    [
        ("127.0.0.1", True),
        ("127.1.2.3", True),
        ("::1", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("192.168.1.5", False),
        ("::", False),
        ("station.lan", False),
    ],
)
def test_loopback_detection(host, loop):
    assert is_loopback(host) is loop


def test_bind_beyond_loopback_needs_a_token_or_a_forcing_flag():
    assert check_bind("127.0.0.1", None, False) is None
    assert check_bind("0.0.0.0", "tok", False) is None
    with pytest.raises(ValueError, match="--allow-insecure-bind"):
        check_bind("0.0.0.0", None, False)
    warning = check_bind("0.0.0.0", None, True)
    assert warning.startswith("WARNING") and "steer the vehicle" in warning


def test_origin_rules():
    own = "http://127.0.0.1:8765"
    assert origin_allowed(None, own, None)  # not a browser
    assert origin_allowed("http://127.0.0.1:8765", own, None)
    assert not origin_allowed("http://evil.example", own, None)
    assert origin_allowed("https://ops.lan", own, frozenset({"https://ops.lan"}))
    assert not origin_allowed(own, own, frozenset({"https://ops.lan"}))
