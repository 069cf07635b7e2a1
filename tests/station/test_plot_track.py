"""The x-y ground-track figure draws the search apart from the landing."""

from __future__ import annotations

import numpy as np
import pytest

from dynmarker.station.plot import SEARCH_PHASES, xy_track_figure


def test_track_figure_draws_the_search_part(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    figs = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    p = np.array([[2.0, 0.5, 2.5], [2.0, 0.5, 4.0], [1.0, 0.5, 5.0], [0.0, 0.0, 0.0]])
    phase = ["acquire", "search_climb", "search", "descend"]
    out = xy_track_figure(tmp_path / "xy.png", p, phase)
    assert out.exists() and out.stat().st_size > 1000
    ax = figs[0].axes[0]
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    # the search line holds the search frames only (NaN elsewhere)
    xs = lines["search"].get_xdata()
    assert np.isnan(xs[0]) and np.isnan(xs[3]) and list(xs[1:3]) == [2.0, 1.0]
    assert list(lines["landing"].get_xdata()) == [2.0, 2.0, 1.0, 0.0]
    real_close(figs[0])
    assert "search" in SEARCH_PHASES and "search_climb" in SEARCH_PHASES
    with pytest.raises(ValueError, match="same length"):
        xy_track_figure(tmp_path / "bad.png", p, phase[:2])
