"""Shared by the transport tests (importable: conftest puts this directory on sys.path)."""

from dynmarker.markers.screen import ScreenGeometry
from dynmarker.transports.server import display_ws_url

SMALL_SCREEN = ScreenGeometry(width_px=320, height_px=240, px_per_mm=2.0)


class Station:
    def __init__(self, hub, runner, port, token):
        self.hub, self.runner, self.port, self.token = hub, runner, port, token

    def url(self, token="__same__"):
        return display_ws_url("127.0.0.1", self.port, self.token if token == "__same__" else token)
