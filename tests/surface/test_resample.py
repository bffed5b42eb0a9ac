"""Resampling, cropping and filling: exact on linear/harmonic maps, NaN never bleeds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrfpos.errors import InputError
from mrfpos.surface.map import SurfaceMap
from mrfpos.surface.resampling import crop, fill_dropouts, resample, resample_to, sample


def plane_map(n=41, dx=0.5, holes=None):
    m = SurfaceMap(np.zeros((n, n + 6)), dx_mm=dx)
    X, Y = m.grid()
    h = 3.0 + 2.0 * X - 1.5 * Y
    if holes is not None:
        h = np.where(holes(X, Y), np.nan, h)
    return m.with_heights(h)


def test_sample_is_exact_on_a_plane_and_on_grid_points():
    m = plane_map()
    x = np.array([0.1, -3.3, 7.77])
    y = np.array([0.2, 4.1, -2.05])
    np.testing.assert_allclose(sample(m, x, y), 3 + 2 * x - 1.5 * y, atol=1e-12)
    X, Y = m.grid()
    np.testing.assert_allclose(sample(m, X, Y), m.height_nm, atol=1e-12)
    # outside the grid: NaN
    assert np.isnan(sample(m, m.x_mm[-1] + 0.1, 0.0))


def test_nan_does_not_bleed_and_nothing_is_invented():
    m = plane_map(holes=lambda X, Y: np.hypot(X - 2, Y + 1) < 3)
    r = resample(m, dx_mm=0.3)
    ok = r.valid
    X, Y = r.grid()
    np.testing.assert_allclose(r.height_nm[ok], (3 + 2 * X - 1.5 * Y)[ok], atol=1e-9)
    # every valid output point has all its source neighbours valid: none inside the hole
    assert not np.any(ok & (np.hypot(X - 2, Y + 1) < 3))
    # and the data away from the hole survives
    assert np.all(ok[np.hypot(X - 2, Y + 1) > 3 + 2 * 0.5])


def test_resample_to_same_grid_is_identity(rng):
    h = rng.normal(0, 1, (20, 25))
    h[rng.random(h.shape) < 0.3] = np.nan
    m = SurfaceMap(h, dx_mm=0.2)
    r = resample_to(m, m)
    np.testing.assert_array_equal(r.height_nm, m.height_nm)


def test_coarsening_averages_and_keeps_the_centre():
    m = plane_map(n=81, dx=0.25)
    r = resample(m, dx_mm=1.0)
    assert r.dx_mm == 1.0
    # same centre, whole pixels within the old span
    assert np.mean(r.x_mm) == pytest.approx(np.mean(m.x_mm))
    assert r.x_mm[0] >= m.x_mm[0] - 1e-12 and r.x_mm[-1] <= m.x_mm[-1] + 1e-12
    # a box average of a plane is the plane (away from the border)
    X, Y = r.grid()
    inner = (np.abs(X) < 8) & (np.abs(Y) < 8)
    np.testing.assert_allclose(r.height_nm[inner], (3 + 2 * X - 1.5 * Y)[inner], atol=1e-9)


def test_coarsening_suppresses_aliasing():
    m = SurfaceMap(np.zeros((200, 200)), dx_mm=0.1)
    X, _ = m.grid()
    h = np.cos(2 * np.pi * X / 0.4)  # period 4 px: aliases badly at 1 mm
    coarse = resample(m.with_heights(h), dx_mm=0.8)
    naive = resample(m.with_heights(h), dx_mm=0.8, antialias=False)
    # the ripple averages to 0 locally; point sampling aliases it to a constant (cos 45°)
    assert np.nanmax(np.abs(naive.height_nm)) > 0.7
    assert np.nanmax(np.abs(coarse.height_nm)) < 0.25


@settings(max_examples=40, deadline=None, derandomize=True)
@given(dx=st.floats(0.05, 3.0), seed=st.integers(0, 2**16))
def test_no_valid_point_appears_where_the_source_had_none(dx, seed):
    rng = np.random.default_rng(seed)
    h = rng.normal(0, 1, (15, 17))
    h[rng.random(h.shape) < 0.4] = np.nan
    m = SurfaceMap(h, dx_mm=0.5)
    r = resample(m, dx_mm=dx, antialias=False)
    X, Y = r.grid()
    # nearest source point of every valid output point is valid
    i = np.clip(np.rint((X - m.x_mm[0]) / 0.5).astype(int), 0, 16)
    j = np.clip(np.rint((Y - m.y_mm[0]) / 0.5).astype(int), 0, 14)
    assert np.all(m.valid[j, i][r.valid])
    lo, hi = np.nanmin(h), np.nanmax(h)
    assert np.all((r.height_nm[r.valid] >= lo - 1e-12) & (r.height_nm[r.valid] <= hi + 1e-12))


def test_crop():
    m = plane_map()
    c = crop(m, 8.0)
    assert c.valid_diameter_mm() == pytest.approx(8.0, abs=2 * m.dx_mm)
    assert c.shape[0] <= 8.0 / m.dx_mm + 2
    X, Y = c.grid()
    np.testing.assert_allclose(c.height_nm[c.valid], (3 + 2 * X - 1.5 * Y)[c.valid])
    with pytest.raises(InputError):
        crop(m, 1.0, center_mm=(100.0, 0.0))


@pytest.mark.parametrize(
    "form",
    [lambda X, Y: 3 + 2 * X - 1.5 * Y, lambda X, Y: X**2 - Y**2 + 0.5 * X * Y],
)
def test_laplace_fill_is_exact_for_harmonic_forms(form):
    m = SurfaceMap(np.zeros((40, 50)), dx_mm=1.0)
    X, Y = m.grid()
    truth = form(X, Y)
    holes = (np.hypot(X - 5, Y - 3) < 6) | ((np.abs(X + 12) < 2) & (np.abs(Y) < 10))
    f = fill_dropouts(m.with_heights(np.where(holes, np.nan, truth)))
    assert f.valid.all()
    np.testing.assert_allclose(f.height_nm, truth, atol=1e-8)
    assert f.meta["filled"] == holes.sum()


def test_fill_only_inside_the_aperture():
    m = plane_map(holes=lambda X, Y: (np.hypot(X - 1, Y) < 2.5) | (np.hypot(X, Y) > 8))
    f = fill_dropouts(m, aperture_mm=16.0)
    X, Y = f.grid()
    inside = np.hypot(X, Y) <= 8
    assert f.valid[inside].all()
    assert not f.valid[~inside].any()
    np.testing.assert_allclose(f.height_nm[inside], (3 + 2 * X - 1.5 * Y)[inside], atol=1e-8)


def test_gerchberg_recovers_a_band_limited_map():
    n = 64
    m = SurfaceMap(np.zeros((n, n)), dx_mm=1.0)
    X, Y = m.grid()
    truth = np.cos(2 * np.pi * X / 32) + 0.5 * np.sin(2 * np.pi * (X + Y) / 40)
    hole = np.hypot(X - 4, Y + 2) < 5
    data = np.where(hole, np.nan, truth)
    lap = fill_dropouts(m.with_heights(data))
    ger = fill_dropouts(
        m.with_heights(data), method="gerchberg", iterations=200, cutoff_cycles_per_pixel=0.06
    )
    err_l = np.max(np.abs(lap.height_nm - truth)[hole])
    err_g = np.max(np.abs(ger.height_nm - truth)[hole])
    assert err_g < 0.5 * err_l
    np.testing.assert_array_equal(ger.height_nm[~hole], truth[~hole])


def test_fill_errors():
    m = SurfaceMap(np.full((4, 4), np.nan), dx_mm=1.0)
    with pytest.raises(InputError, match="nothing to fill"):
        fill_dropouts(m)
    with pytest.raises(InputError, match="method"):
        fill_dropouts(plane_map(), method="magic")
    with pytest.raises(InputError, match="spacing"):
        resample(plane_map(), dx_mm=0.0)
