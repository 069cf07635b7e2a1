"""The display-policy core on its own: events in with explicit ``now``, actions out.

No sockets, no sleeps, no clock: every time is an argument.
"""

import math

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import WhyCon
from dynmarker.protocol import close_codes
from dynmarker.protocol import display_policy as dp
from dynmarker.protocol.events import (
    AckRefused,
    ChangeUnconfirmed,
    ClockSynced,
    DisplayConnected,
    DisplayDisconnected,
    ShowDisplayed,
    ShowNotShown,
    ShowReceived,
)

BIG = ScreenGeometry(width_px=1280, height_px=720, px_per_mm=4.0)  # 320 x 180 mm
TINY = ScreenGeometry(width_px=16, height_px=16, px_per_mm=4.0)  # 4 x 4 mm
SPEC = WhyCon(outer_diameter_mm=100, inner_diameter_mm=50)


def hello(display_id, screen=BIG, t_s=0.0):
    return DisplayConnected(display_id, "test", screen, 60.0, None, t_s)


def displayed(config_id, t0, tb, tc, seq=0, rtt=0.002):
    return ShowDisplayed(seq, config_id, t0, None, tb, tc, tb - t0, tc - t0, 0.0, rtt, 0)


def connect(policy, sid, display_id, now, screen=BIG, auth_error=None):
    policy.handle(dp.SocketOpened(sid), now)
    policy.handle(dp.HelloReceived(sid, hello(display_id, screen, now), auth_error), now)
    return policy.actions_to_perform()


def test_first_display_controls_and_a_mirror_gets_the_current_config_again():
    p = dp.DisplayPolicy()
    acts = connect(p, "s1", "tablet", 0.0)
    assert acts == [dp.Admit("s1", "tablet", True), dp.Report(hello("tablet"))]
    p.handle(dp.ShowRequested(7, SPEC), 1.0)
    assert p.actions_to_perform() == [dp.SendShow("s1", 7, SPEC)]
    acts = connect(p, "s2", "mirror", 2.0)
    # A mirror is admitted and sent the current config, but nothing is reported.
    assert acts == [dp.Admit("s2", "mirror", False), dp.SendShow("s2", 7, SPEC)]
    assert p.controlling_session() == "s1" and p.is_controlling("s1")
    assert not p.is_controlling("s2")


def test_a_socket_that_never_said_hello_closing_is_not_display_down():
    p = dp.DisplayPolicy()
    connect(p, "s1", "tablet", 0.0)
    p.handle(dp.SocketOpened("x"), 1.0)
    p.handle(dp.SocketClosed("x"), 1.1)
    p.handle(dp.SocketOpened("y"), 1.2)
    p.handle(dp.SocketClosed("y"), 1.3)
    acts = p.actions_to_perform()
    assert not [a for a in acts if isinstance(a, dp.Report)]
    assert [a.key for a in acts if isinstance(a, dp.Log)] == ["closed-before-hello"]
    assert p.n_closed_before_hello == 2 and p.log_counts["closed-before-hello"] == 2
    # The controlling display's loss is.
    p.handle(dp.SocketClosed("s1"), 2.0)
    assert p.actions_to_perform() == [dp.Report(DisplayDisconnected("tablet", "s1", 2.0))]


def test_a_mirror_closing_is_not_display_down():
    p = dp.DisplayPolicy()
    connect(p, "s1", "tablet", 0.0)
    connect(p, "s2", "mirror", 0.5)
    p.handle(dp.SocketClosed("s2"), 1.0)
    acts = p.actions_to_perform()
    assert acts == [dp.Log("mirror-closed:mirror", "display mirror closed")]


def test_only_the_controlling_displays_acks_are_reported():
    p = dp.DisplayPolicy()
    connect(p, "s1", "tablet", 0.0)
    connect(p, "s2", "mirror", 0.0)
    p.handle(dp.ShowRequested(1, SPEC), 1.0)
    p.actions_to_perform()
    rx = ShowReceived(0, 1, 1.0, 1.01, 1.02)
    ev_mirror = displayed(1, 1.0, 1.03, 1.05)
    p.handle(dp.SessionEvent("s2", rx), 1.02)
    p.handle(dp.SessionEvent("s2", ev_mirror), 1.05)
    acts = p.actions_to_perform()
    assert acts == [dp.RecordChange("s2", "mirror", ev_mirror)]  # kept, not reported
    ev = displayed(1, 1.0, 1.04, 1.06)
    p.handle(dp.SessionEvent("s1", rx), 1.02)
    p.handle(dp.SessionEvent("s1", ev), 1.06)
    acts = p.actions_to_perform()
    assert acts == [dp.Report(rx), dp.RecordChange("s1", "tablet", ev), dp.Report(ev)]
    p.handle(dp.SessionEvent("s2", ClockSynced(0.0, 0.001, 0.0, 0.001, 1.1)), 1.1)
    assert p.actions_to_perform() == []


def test_impossible_displayed_times_are_refused_and_logged_once():
    p = dp.DisplayPolicy(dp.PolicyConfig(allowed_skew_s=0.02))
    connect(p, "s1", "tablet", 0.0)
    bad = [
        displayed(1, 10.0, 10.0 - 5.0, 10.05),  # 5 s before the show was sent
        displayed(1, 10.0, 10.05 + 0.03, 10.05),  # after the ack arrived, beyond the skew
        displayed(1, 10.0, math.inf, 10.05),
        displayed(1, 10.0, -1e308, 10.05),
    ]
    for ev in bad:
        p.handle(dp.SessionEvent("s1", ev), 10.05)
    acts = p.actions_to_perform()
    refused = [a.event for a in acts if isinstance(a, dp.Report)]
    assert [type(e) for e in refused] == [AckRefused] * 4
    assert "not finite" in refused[2].reason
    assert [a for a in acts if isinstance(a, dp.Log)] == [
        dp.Log("ack-refused:tablet", f"tablet: {refused[0].reason}")
    ]
    assert not [a for a in acts if isinstance(a, dp.RecordChange)]
    assert p.n_acks_refused == 4
    # Within [t0 - skew, tc + skew] (skew = 0.02 + rtt / 2) it counts.
    ok = displayed(1, 10.0, 10.0 - 0.02, 10.05, rtt=0.002)
    p.handle(dp.SessionEvent("s1", ok), 10.05)
    assert p.actions_to_perform()[-1] == dp.Report(ok)


def test_a_small_mirror_cannot_veto_what_the_controlling_display_shows():
    p = dp.DisplayPolicy()
    connect(p, "s1", "tablet", 0.0)
    connect(p, "s2", "tiny", 0.0, screen=TINY)
    p.handle(dp.ShowRequested(3, SPEC), 1.0)
    acts = p.actions_to_perform()
    assert acts[0] == dp.SendShow("s1", 3, SPEC)
    assert [a for a in acts if isinstance(a, dp.SendShow)] == [dp.SendShow("s1", 3, SPEC)]
    assert [a.key for a in acts if isinstance(a, dp.Log)] == ["unfit:tiny"]
    assert p.current == (3, SPEC)


def test_a_spec_the_controlling_display_cannot_show_is_sent_nowhere():
    p = dp.DisplayPolicy()
    connect(p, "s1", "tiny", 0.0, screen=TINY)
    connect(p, "s2", "big", 0.0)
    p.handle(dp.ShowRequested(3, SPEC), 1.0)
    acts = p.actions_to_perform()
    assert not [a for a in acts if isinstance(a, dp.SendShow)]
    (rep,) = [a.event for a in acts if isinstance(a, dp.Report)]
    assert isinstance(rep, ShowNotShown) and rep.config_id == 3 and rep.display_id == "tiny"
    assert "does not fit" in rep.reason or "mm" in rep.reason
    assert p.current is None and p.get_timer() is None


def test_an_unconfirmed_change_is_reported_once_at_its_bound():
    p = dp.DisplayPolicy(dp.PolicyConfig(unconfirmed_after_s=1.0))
    connect(p, "s1", "tablet", 0.0)
    p.handle(dp.ShowRequested(1, SPEC), 10.0)
    p.actions_to_perform()
    assert p.get_timer() == 11.0
    p.handle_timer(10.5)
    assert p.actions_to_perform() == []
    p.handle_timer(11.0)
    acts = p.actions_to_perform()
    assert acts[0] == dp.Report(ChangeUnconfirmed(1, 10.0, 11.0))
    assert p.get_timer() is None
    p.handle_timer(20.0)
    assert p.actions_to_perform() == []
    # A confirmed change arms nothing.
    p.handle(dp.ShowRequested(2, SPEC), 30.0)
    p.handle(dp.SessionEvent("s1", displayed(2, 30.0, 30.04, 30.06)), 30.06)
    assert p.get_timer() is None


def test_a_mirrors_ack_does_not_confirm_a_change():
    p = dp.DisplayPolicy(dp.PolicyConfig(unconfirmed_after_s=1.0))
    connect(p, "s1", "tablet", 0.0)
    connect(p, "s2", "mirror", 0.0)
    p.handle(dp.ShowRequested(1, SPEC), 10.0)
    p.handle(dp.SessionEvent("s2", displayed(1, 10.0, 10.04, 10.06)), 10.06)
    assert p.get_timer() == 11.0


def test_admission_refuses_bad_tokens_and_live_duplicates_but_replaces_silent_ones():
    p = dp.DisplayPolicy(dp.PolicyConfig(stale_after_s=2.5))
    acts = connect(p, "s0", "tablet", 0.0, auth_error="wrong token")
    assert acts == [dp.CloseDisplay("s0", "unauthorized", "wrong token", close_codes.UNAUTHORIZED)]
    assert p.controller_id is None  # a refused hello claims nothing
    connect(p, "s1", "tablet", 0.0)
    p.handle(dp.FrameHeard("s1"), 2.0)
    acts = connect(p, "s2", "tablet", 4.0)  # s1 heard 2.0 s ago: alive
    assert [type(a) for a in acts] == [dp.CloseDisplay]
    assert acts[0].session_id == "s2" and acts[0].close_code == close_codes.DUPLICATE_DISPLAY
    acts = connect(p, "s3", "tablet", 4.6)  # s1 silent 2.6 s: replaced
    assert acts[0] == dp.CloseDisplay(
        "s1",
        "duplicate_display",
        "silent for 2.6 s, replaced by a new connection",
        close_codes.DUPLICATE_DISPLAY,
    )
    assert acts[1] == dp.Admit("s3", "tablet", True)
    # The replaced socket's close is not display down.
    p.handle(dp.SocketClosed("s1"), 4.7)
    assert p.actions_to_perform() == []
    assert p.controlling_session() == "s3"


def test_the_core_reads_no_clock_and_imports_no_io():
    import subprocess
    import sys

    code = (
        "import sys, time\n"
        "def boom(*a, **k): raise AssertionError('clock read')\n"
        "time.time = time.monotonic = time.perf_counter = boom\n"
        "import dynmarker.protocol.display_policy as m\n"
        "from dynmarker.markers.screen import ScreenGeometry\n"
        "from dynmarker.markers.specs import WhyCon\n"
        "from dynmarker.protocol.events import DisplayConnected\n"
        "p = m.DisplayPolicy()\n"
        "s = ScreenGeometry(width_px=640, height_px=480, px_per_mm=4.0)\n"
        "p.handle(m.SocketOpened('a'), 0.0)\n"
        "p.handle(m.HelloReceived('a', DisplayConnected('d', 'x', s, 60.0, None, 0.0)), 0.0)\n"
        "p.handle(m.ShowRequested(1, WhyCon(outer_diameter_mm=50, inner_diameter_mm=25)), 1.0)\n"
        "p.handle_timer(5.0)\n"
        "assert len(p.actions_to_perform()) >= 4\n"
        "bad = [n for n in ('asyncio', 'websockets', 'aiohttp', 'cv2') if n in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
