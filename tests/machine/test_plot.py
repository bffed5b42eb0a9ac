"""The program figure: the dwell map where the grid is, the path where the program goes,
the head angles the program holds."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib import colormaps

import mrfpos.report.machine as report_machine
from mrfpos.machine.program import plan_program
from mrfpos.report.machine import plot_program
from tests._figures import PNG, drawn, kept_figures, near, pixel


def _rgb(cmap: str, t: float) -> tuple[int, int, int]:
    return tuple(round(255 * float(v)) for v in colormaps[cmap](t)[:3])  # type: ignore[return-value]


def test_plot_program_draws_the_dwell_the_path_and_the_angles(tmp_path, monkeypatch):
    x = np.linspace(-40, 40, 9)
    X, _ = np.meshgrid(x, x)
    dwell = {"x_mm": x, "y_mm": x, "dwell_s": 1.0 + (X + 40) / 80}  # 1 s at −x … 2 s at +x
    prog = plan_program(dwell, "sphere", [5.0, -3.0, 0.0, 0.0, 0.0, 0.0])
    with kept_figures(monkeypatch, report_machine) as figs:
        out = plot_program(prog, tmp_path / "p.png")
    assert out.read_bytes()[:8] == PNG
    fig = figs[0]
    ax0, ax1, ax2 = fig.axes[:3]
    # the dwell map in the workpiece frame, on the grid's extent, +x on the right
    assert (ax0.get_xlabel(), ax0.get_ylabel()) == ("x (mm)", "y (mm)")
    assert list(ax0.images[0].get_extent()) == [-40.0, 40.0, -40.0, 40.0]
    np.testing.assert_array_equal(ax0.images[0].get_array(), dwell["dwell_s"])
    image = drawn(fig)
    assert near(pixel(image, ax0, -38.0, 0.0, around=1), _rgb("viridis", 0.0))
    assert near(pixel(image, ax0, 38.0, 0.0, around=1), _rgb("viridis", 1.0))
    # the path: machine X, Y of the program's moves (the pose shifts it by +5, −3)
    assert (ax1.get_xlabel(), ax1.get_ylabel()) == ("X (mm)", "Y (mm)")
    seg = np.concatenate(ax1.collections[0].get_segments())
    xy = prog.xyz_mm[:, :2]
    assert np.all(seg.min(axis=0) >= xy.min(axis=0) - 1e-9)
    assert np.all(seg.max(axis=0) <= xy.max(axis=0) + 1e-9)
    assert seg[:, 0].mean() == pytest.approx(5.0, abs=2.0)
    assert seg[:, 1].mean() == pytest.approx(-3.0, abs=2.0)
    # the head angles, A and B of every point, against the path length
    a, b = ax2.lines[:2]
    np.testing.assert_array_equal(a.get_ydata(), prog.ab_deg[:, 0])
    np.testing.assert_array_equal(b.get_ydata(), prog.ab_deg[:, 1])
    assert a.get_xdata()[-1] == pytest.approx(prog.segment_length_mm.sum() / 1e3)
    assert ax2.get_ylabel() == "head angle (deg)"


def test_a_three_axis_program_has_no_angle_panel(tmp_path, monkeypatch):
    x = np.linspace(-40, 40, 9)
    three = plan_program(
        {"x_mm": x, "y_mm": x, "dwell_s": np.ones((9, 9))}, "flat", np.zeros(6), five_axis=False
    )
    with kept_figures(monkeypatch, report_machine) as figs:
        plot_program(three, tmp_path / "q.png")
    ax2 = figs[0].axes[2]
    assert not ax2.axison and not ax2.lines
    assert [t.get_text() for t in ax2.texts] == ["three-axis: tool axis +Z"]
