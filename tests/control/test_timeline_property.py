"""Property: whatever the delays (within the margin's assumptions), the timeline and
the id banks never pair a frame with a model that was not on screen."""

from hypothesis import given, settings
from hypothesis import strategies as st

from dynmarker.control.id_banks import BankKey
from dynmarker.control.timeline import MarkerTimeline
from dynmarker.markers.specs import ArucoBoard

CAPTURE_ERR = 0.006
SYNC_ERR = 0.002
MARGIN = CAPTURE_ERR + SYNC_ERR


def _spec(k: int) -> ArucoBoard:
    return ArucoBoard(ids=((k % 2) * 25,), marker_length_mm=20.0 + k)  # every model differs


changes = st.lists(
    st.tuples(
        st.floats(0.0, 0.4),  # gap to the previous t0 (rapid changes included)
        st.floats(0.0, 0.2),  # d_ms
        st.floats(0.0, 0.05),  # d_ack
        st.floats(-SYNC_ERR, SYNC_ERR),  # clock-sync error on tb
    ),
    min_size=2,
    max_size=12,
)
frames = st.lists(
    st.tuples(
        st.floats(0.0, 4.0),  # true capture time
        st.floats(-CAPTURE_ERR, CAPTURE_ERR),  # error of its estimate
        st.floats(0.0, 0.3),  # capture -> pose ready
    ),
    min_size=1,
    max_size=40,
)


@settings(max_examples=300, deadline=None)
@given(changes, frames, st.booleans())
def test_no_frame_is_ever_paired_with_a_model_that_was_not_shown(chs, frs, use_banks):
    t0, tb_prev = 0.0, -1.0
    configs = []
    for k, (gap, d_ms, d_ack, sync) in enumerate(chs):
        t0 += gap
        tb = max(t0 + d_ms, tb_prev + 1e-6)  # the display shows configs in order
        tb_prev = tb
        configs.append((k, t0, tb, tb + d_ack, tb + sync))
    events = [(c[1], 0, "cmd", c) for c in configs]
    events += [(c[3], 1, "ack", c) for c in configs]
    events += [(t + lat, 2, "frame", (t, err)) for t, err, lat in frs]
    events.sort(key=lambda e: (e[0], e[1]))
    tl = MarkerTimeline("timeline", frame_period_s=1 / 30, margin_s=MARGIN)
    for now, _, kind, p in events:
        if kind == "cmd":
            k = p[0]
            tl.commanded(k, _spec(k), p[1], bank=BankKey("aruco_board", k % 2))
        elif kind == "ack":
            tl.displayed(p[0], tb_s=p[4], tc_s=p[3])
        else:
            t_true, err = p
            shown = [c for c in configs if c[2] <= t_true]
            if not shown:
                continue
            truth = shown[-1][0]
            bank = BankKey("aruco_board", truth % 2) if use_banks else None
            res = tl.lookup(t_true + err, now, detected_bank=bank)
            if not res.ambiguous:
                assert res.model_spec == _spec(truth), (res, truth)
