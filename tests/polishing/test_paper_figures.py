"""The paper's Figs. 4 and 6 by experiment (docs/polishing.md, "Figs. 3–7"), on the 1 mm
flat set-up; the default 0.5 mm numbers are in the docs and the benchmark."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrfpos.polishing import default_surface_map, plan_polishing, simulate
from mrfpos.polishing.sweeps import PAPER_ETA


def test_x_and_c_against_figure_4(flat_plan_1mm):
    x = simulate(flat_plan_1mm, g_error=[0.4, 0, 0, 0, 0, 0]).eta
    assert x == pytest.approx(PAPER_ETA["x_0.4mm"], abs=0.03)
    part = simulate(flat_plan_1mm, g_error=[0, 0, 0, 0, 0, 10.0]).eta
    spot = simulate(flat_plan_1mm, g_error=[0, 0, 0, 0, 0, 10.0], c_mode="spot").eta
    # the paper's eq. 5 turns only the spot: much closer to its 87.10 % than the part turning
    assert part < 0.7 < spot
    assert spot == pytest.approx(PAPER_ETA["c_10deg"], abs=0.05)


def test_the_normal_error_hypotheses_of_figure_6(flat_plan_1mm):
    plan = flat_plan_1mm
    uniform20 = simulate(plan, normal_offset_mm=0.02).eta
    uniform10 = simulate(plan, normal_offset_mm=0.01).eta
    tilt = math.degrees(math.atan(0.020 / 50.0))  # a tilt whose normal error peaks at 20 µm
    tilt20 = simulate(plan, g_error=[0, 0, 0, tilt, 0, 0]).eta
    # a uniform 20 µm and a tilt map with a 20 µm maximum both fall far below 68.99 %;
    # a uniform depth error of half the stated value reproduces it
    assert uniform20 < 0.5 and tilt20 < 0.3
    assert uniform10 == pytest.approx(PAPER_ETA["normal_0.02mm"], abs=0.06)


def test_eta_does_not_depend_on_the_maps_amplitude(flat_plan_1mm):
    m = default_surface_map(pixel_mm=1.0)
    half = plan_polishing(m.with_heights(0.5 * m.height_nm), workpiece="flat", spacing_mm=1.0)
    for kw in ({"normal_offset_mm": 0.02}, {"g_error": [0.4, 0, 0, 0, 0, 0]}):
        a = simulate(flat_plan_1mm, **kw).eta
        b = simulate(half, **kw).eta
        assert a == pytest.approx(b, rel=1e-6)
    np.testing.assert_allclose(half.ideal[0], 0.5 * flat_plan_1mm.ideal[0], rtol=1e-6)
