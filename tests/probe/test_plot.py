"""The probe figures: the residuals where the contacts are, the DOF bars at their values,
Fig. 19's curve."""

from __future__ import annotations

import numpy as np
import pytest

import mrfpos.probe.plot as probe_plot
from mrfpos.probe.compensation import fit_equidistant_profile
from mrfpos.probe.localize import locate
from mrfpos.probe.noise import TOLERANCES
from mrfpos.probe.plot import plot_equidistant_error, plot_localization
from tests._figures import PNG, drawn, kept_figures, near, pixel

from .conftest import exact_setup


def test_localization_figure(tmp_path, workpieces, monkeypatch):
    wp = workpieces["asphere-1"]
    g = np.array([0.01, 0.02, 0.0, 0.01, 0.0, 0.2])
    _, exact, vis = exact_setup(wp, g)
    pts = exact + np.random.default_rng(1).normal(0.0, 0.002, exact.shape)  # 2 µm noise
    r = locate(wp, pts, vision=vis, tip_radius=1.0, tolerance="paper")
    assert np.max(np.abs(r.residuals_mm)) > 1e-4  # residuals to show
    with kept_figures(monkeypatch, probe_plot) as figs:
        a = plot_localization(wp, {"joint": r}, pts, tmp_path / "loc.png", truth=g)
        b = plot_localization(wp, {"joint": r}, pts, tmp_path / "loc2.png")
    assert a.read_bytes()[:8] == PNG and b.read_bytes()[:8] == PNG
    with_truth, alone = figs
    ax0, ax1 = with_truth.axes[:2]
    # one dot a contact, coloured by its residual (µm), inside the clear aperture
    sc = ax0.collections[0]
    assert sc.get_offsets().shape == (len(pts), 2)
    assert np.all(np.hypot(*sc.get_offsets().T) <= wp.clear_radius_mm * 1.001)
    np.testing.assert_allclose(sc.get_array(), 1e3 * r.residuals_mm, atol=1e-6)
    assert (ax0.get_xlabel(), ax0.get_ylabel()) == ("x_W (mm)", "y_W (mm)")
    # the bars: |error| / tolerance with the truth, 2σ / tolerance without
    tol = np.array([TOLERANCES[d] for d in "xyzabc"])
    heights = [p.get_height() for p in ax1.patches]
    np.testing.assert_allclose(heights, np.abs(r.pose - g) / tol, rtol=1e-12)
    assert ax1.get_ylabel() == "|error| / tolerance"
    bars = [p.get_height() for p in alone.axes[1].patches]
    np.testing.assert_allclose(bars, 2 * r.std / tol, rtol=1e-12)
    assert alone.axes[1].get_ylabel() == "2σ / tolerance"
    # the dashed limit at 1, drawn between two bars
    image = drawn(with_truth)
    assert ax1.get_ylim()[1] >= 1.0
    row = np.vstack([pixel(image, ax1, x, 1.0, around=1) for x in np.linspace(0.45, 0.55, 5)])
    assert near(row, (0, 0, 0), tol=60)


def test_equidistant_figure(tmp_path, workpieces, monkeypatch):
    profile = fit_equidistant_profile(workpieces["asphere-1"].surface, 1.0, 50.0)
    with kept_figures(monkeypatch, probe_plot) as figs:
        c = plot_equidistant_error(profile, tmp_path / "f.png")
    assert c.read_bytes()[:8] == PNG
    ax = figs[0].axes[0]
    (line,) = ax.lines
    np.testing.assert_array_equal(line.get_xdata(), profile.x_mm)
    np.testing.assert_allclose(line.get_ydata(), 1e6 * profile.error_mm)
    assert ax.get_ylabel() == "f_r − f_r0 (nm)"
    assert np.max(np.abs(line.get_ydata())) == pytest.approx(1e6 * profile.max_error_mm, rel=1e-6)
