"""The convolution model against direct sums over dwell points."""

from __future__ import annotations

import numpy as np
import pytest

from mrfpos.polishing._grid import Convolver, SimGrid
from mrfpos.polishing.pose_removal import removal_map
from mrfpos.polishing.removal import MeasuredRemoval, MRFRemoval


def _direct(field, kernel):
    """H[p] = Σ_q f[q] K[p − q + c], by explicit loops."""
    ny, nx = field.shape
    ky, kx = kernel.shape
    cy, cx = ky // 2, kx // 2
    out = np.zeros_like(field)
    for j in range(ny):
        for i in range(nx):
            if field[j, i] == 0:
                continue
            for a in range(ky):
                for b in range(kx):
                    jj, ii = j + a - cy, i + b - cx
                    if 0 <= jj < ny and 0 <= ii < nx:
                        out[jj, ii] += field[j, i] * kernel[a, b]
    return out


def test_convolver_matches_direct_sum(rng):
    f = rng.normal(size=(12, 15))
    k = rng.normal(size=(5, 7))
    conv = Convolver(f.shape, (7, 9))  # a larger kernel box than the kernel is fine
    spec = conv.spectrum(k)
    np.testing.assert_allclose(conv.convolve(f, spec), _direct(f, k), atol=1e-12)
    g = rng.normal(size=f.shape)
    assert np.vdot(conv.convolve(f, spec), g) == pytest.approx(np.vdot(f, conv.correlate(g, spec)))


def _direct_varying(t, depth, removal, grid):
    """Σ_i t_i R(x − x_i; d_i), each dwell point with its own kernel at its own depth."""
    shape = removal.kernel_shape(float(np.max(depth)), grid.dx_mm)
    out = np.zeros(grid.shape)
    for jd, id_ in zip(*np.nonzero(t), strict=True):
        field = np.zeros(grid.shape)
        field[jd * grid.stride, id_ * grid.stride] = t[jd, id_]
        out += _direct(field, removal.kernel(float(depth[jd, id_]), grid.dx_mm, shape=shape))
    return out


def _case(rng, stride):
    grid = SimGrid(0.5, 12, stride)
    t = rng.uniform(0, 2, size=grid.dwell_shape) * (rng.random(grid.dwell_shape) < 0.3)
    X, Y = grid.dwell_grid()
    depth = 0.25 + 0.015 * np.tanh(X / 4) + 0.004 * np.cos(Y)
    return grid, t, depth


@pytest.mark.parametrize("stride", [1, 2])
def test_depth_varying_removal_is_exact_for_measured_spots(rng, stride, small_spot):
    """Measured spots are linear in depth between levels: the level sum is exact."""
    x = np.arange(-25, 26) * 0.1
    X, Y = np.meshgrid(x, x)
    depths = [0.23, 0.25, 0.27]
    rates = np.stack([small_spot.rate(X + 0.3, Y, d) for d in depths])
    measured = MeasuredRemoval(depths, rates, 0.1)
    grid, t, depth = _case(rng, stride)
    fast = removal_map(t, depth, measured, grid)
    slow = _direct_varying(t, depth, measured, grid)
    np.testing.assert_allclose(fast, slow, atol=1e-10 * slow.max())


def test_depth_varying_removal_approximates_the_parametric_spot(rng):
    """For the MRF model the level sum (5 µm steps) is within a few 0.1 % of the direct sum.

    The floor comes from the kernels' pixel sampling (the D's straight edge moves
    through pixels as the depth changes), not from the level step.
    """
    r = MRFRemoval(wheel_radius_mm=20.0, ribbon_width_mm=6.0)
    grid, t, depth = _case(rng, 1)
    slow = _direct_varying(t, depth, r, grid)
    for step in (0.01, 0.005, 0.002):
        fast = removal_map(t, depth, r, grid, level_step_mm=step)
        assert np.linalg.norm(fast - slow) / np.linalg.norm(slow) < 5e-3
        assert np.abs(fast - slow).max() < 0.01 * slow.max()
        # the depth levels sit on a lattice anchored at the nominal depth (kernels reused
        # across simulations): the clipped first level costs up to ~0.15 % of the volume
        assert fast.sum() == pytest.approx(slow.sum(), rel=2e-3)
