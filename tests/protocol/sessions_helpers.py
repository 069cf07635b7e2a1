"""Shared helpers for the core tests: a station and a display wired by hand."""

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard, WhyCon
from dynmarker.protocol.display_session import DisplaySession
from dynmarker.protocol.events import ShowRequested
from dynmarker.protocol.station_session import StationSession, StationTimings

SCREEN = ScreenGeometry(width_px=640, height_px=480, px_per_mm=4.0)


def spec_for(k: int):
    if k % 2:
        return WhyCon(outer_diameter_mm=60 + k % 40, inner_diameter_mm=30)
    return ArucoBoard(ids=(k % 50,), marker_length_mm=40 + k % 30)


def pair(now=0.0, offset=0.0, **timings):
    st = StationSession("s1", now, timings=StationTimings(**timings))
    dp = DisplaySession("d1", SCREEN, now + offset)
    return st, dp


def pump(st, dp, now, offset=0.0, present=True):
    """Move every queued text both ways at ``now`` until quiet; present shows at once."""
    station_events, display_events = [], []
    for _ in range(20):
        to_display = st.texts_to_send()
        for t in to_display:
            dp.receive_text(t, now + offset)
        ev = dp.events_received()
        display_events += ev
        if present:
            for e in ev:
                if isinstance(e, ShowRequested):
                    dp.presented(e.seq, now + offset)
        to_station = dp.texts_to_send()
        for t in to_station:
            st.receive_text(t, now)
        station_events += st.events_received()
        if not to_display and not to_station:
            break
    return station_events, display_events
