"""Surface figures: files are written (atomically) and titles carry PV and RMS."""

from __future__ import annotations

import numpy as np
import pytest

import mrfpos.surface.plot as surface_plot
from mrfpos.surface.map import Aperture, SurfaceMap
from mrfpos.surface.plot import map_title, plot_before_after, plot_map
from tests._figures import PNG, drawn, kept_figures, pixel


@pytest.fixture
def tilt():
    m = SurfaceMap(np.zeros((41, 41)), dx_mm=0.5)
    X, Y = m.grid()
    return m.with_heights(np.where(np.hypot(X, Y) <= 10, 3 * X, np.nan), source="tilt")


def test_title_numbers(tilt):
    # 3 nm/mm over x in [-10, 10]: PV 60 nm; RMS over the disc = 3 * a / 2 = 15 nm
    t = map_title(tilt)
    assert t.startswith("tilt\nPV 60 nm, RMS ")
    rms = float(t.split("RMS ")[1].split(" nm")[0])
    assert rms == pytest.approx(15.0, rel=0.02)
    assert "in Ø 10 mm" in map_title(tilt, "x", Aperture(10.0))


def test_plot_files(tmp_path, tilt, monkeypatch):
    with kept_figures(monkeypatch, surface_plot) as figs:
        p = plot_map(tilt, tmp_path / "a.png", aperture_mm=18.0)
        q = plot_before_after(
            tilt,
            tilt.with_heights(tilt.height_nm / 4),
            tmp_path / "b.png",
            same_scale=True,
            suptitle="pair",
        )
    assert p.read_bytes()[:8] == PNG and q.read_bytes()[:8] == PNG
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.png", "b.png"]
    one, pair = figs
    ax = one.axes[0]
    # the map on its pixels' extent: 41 pixels of 0.5 mm centred on 0
    im = ax.images[0]
    assert list(im.get_extent()) == [-10.25, 10.25, -10.25, 10.25]
    assert im.get_clim() == pytest.approx((-27.0, 27.0))  # ± the largest height in Ø 18 mm
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x (mm)", "y (mm)")
    (circle,) = ax.lines  # the aperture, dashed, radius 9 mm
    assert np.max(np.hypot(circle.get_xdata(), circle.get_ydata())) == pytest.approx(9.0)
    title = ax.get_title()  # in Ø 18 mm: PV 2 · 3 · 9 = 54 nm, RMS 3 · 9 / 2 = 13.5 nm
    assert title.startswith("tilt\nPV 54 nm, RMS ") and title.endswith("in Ø 18 mm")
    assert float(title.split("RMS ")[1].split(" nm")[0]) == pytest.approx(13.5, rel=0.02)
    # +x is high (red in RdBu_r), −x low (blue): the map is not mirrored
    image = drawn(one)
    hi, lo = pixel(image, ax, 8.0, 0.0, around=1), pixel(image, ax, -8.0, 0.0, around=1)
    assert np.all(hi[:, 0] > hi[:, 2] + 80) and np.all(lo[:, 2] > lo[:, 0] + 80)
    # same_scale: both panels take the range of "before"
    a, b = pair.axes[:2]
    assert a.images[0].get_clim() == b.images[0].get_clim() == pytest.approx((-30.0, 30.0))
    assert pair._suptitle.get_text() == "pair"
