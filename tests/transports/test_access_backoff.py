import random

import pytest

from dynmarker.transports.access import (
    AccessPolicy,
    check_bind,
    is_loopback,
    make_token,
    split_host_header,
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


def test_a_token_never_starts_with_a_dash(monkeypatch):
    # CI once drew a token starting with '-': "--token <it>" then read as an
    # option and the landing's station refused its own command line.
    import dynmarker.transports.access as access

    draws = iter(["-leading-dash-token-xx", "-another-one-xxxxxxxx", "fine-token-xxxxxxxxxx"])
    monkeypatch.setattr(access.secrets, "token_urlsafe", lambda n: next(draws))
    assert access.make_token() == "fine-token-xxxxxxxxxx"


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


def test_host_header_parsing():
    assert split_host_header("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert split_host_header("[::1]:80") == ("::1", 80)
    assert split_host_header("Station.LAN.") == ("station.lan", None)
    for bad in (None, "", "a b", "x:notaport", "[::1", "evil.example/x", "u@host"):
        assert split_host_header(bad) is None, bad


def test_host_allow_list_refuses_a_rebound_name():
    policy = AccessPolicy(display_token="t")
    assert policy.host_refusal("127.0.0.1:8765") is None
    assert policy.host_refusal("localhost:8765") is None
    assert policy.host_refusal("[::1]:8765") is None
    assert "evil.example" in policy.host_refusal("evil.example:8765")
    assert "--public-host" in policy.host_refusal("station.lan:8765")
    policy.allow_hosts(["Station.LAN", "0.0.0.0"])
    assert policy.host_refusal("station.lan:8765") is None
    assert "0.0.0.0" not in policy.allowed_hosts  # a wildcard is not a name
    assert policy.host_refusal(None) is not None


def test_origin_rules():
    policy = AccessPolicy()
    host = "127.0.0.1:8765"
    assert policy.origin_refusal(None, host) is None  # not a browser
    assert policy.origin_refusal("http://127.0.0.1:8765", host) is None
    assert policy.origin_refusal("http://localhost:8765", host) is None  # another allowed name
    assert policy.origin_refusal("http://evil.example", host) is not None
    # DNS rebinding: Host and Origin agree, but neither names the station.
    assert policy.origin_refusal("http://evil.example:8765", "evil.example:8765") is not None
    assert policy.origin_refusal("http://127.0.0.1:9999", host) is not None  # other port
    assert policy.origin_refusal("null", host) is not None
    listed = AccessPolicy(allowed_origins=frozenset({"https://ops.lan"}))
    assert listed.origin_refusal("https://ops.lan", host) is None


def test_operator_token_defaults_to_the_display_token():
    assert AccessPolicy(display_token="d").operator_token_ok("d")
    assert not AccessPolicy(display_token="d").operator_token_ok(None)
    separate = AccessPolicy(display_token="d", operator_token="o")
    assert separate.operator_token_ok("o") and not separate.operator_token_ok("d")
    assert AccessPolicy().operator_token_ok(None)  # no token at all: loopback only
