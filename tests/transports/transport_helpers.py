"""Shared by the transport tests (importable: conftest puts this directory on sys.path)."""

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.markers.specs import ArucoBoard, WhyCon
from dynmarker.transports.server import display_ws_url

SMALL_SCREEN = ScreenGeometry(width_px=320, height_px=240, px_per_mm=2.0)


class Station:
    def __init__(self, hub, runner, port, token):
        self.hub, self.runner, self.port, self.token = hub, runner, port, token

    def url(self, token="__same__"):
        return display_ws_url("127.0.0.1", self.port, self.token if token == "__same__" else token)


def spec_for(k: int):
    kinds = k % 3
    if kinds == 0:
        return WhyCon(outer_diameter_mm=40 + k % 50, inner_diameter_mm=20)
    if kinds == 1:
        return ArucoBoard(ids=(k % 50,), marker_length_mm=30 + k % 40)
    return ArucoBoard(
        ids=(k % 46, k % 46 + 1, k % 46 + 2, k % 46 + 3),
        cols=2,
        rows=2,
        marker_length_mm=20,
        separation_mm=4,
        rotation_deg=(k * 7) % 360,
    )
