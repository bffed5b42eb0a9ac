"""The measuring program's travel order (mrfpos.machine.travel)."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mrfpos.machine.travel import path_length, short_path

_points = st.integers(1, 9).flatmap(
    lambda n: arrays(float, (n, 2), elements=st.floats(-200, 200, allow_nan=False))
)


@settings(max_examples=60, deadline=None)
@given(_points)
def test_a_short_path_is_a_permutation_no_longer_than_the_given_order(p):
    order = short_path(p)
    assert sorted(order.tolist()) == list(range(len(p)))
    assert path_length(p, order) <= path_length(p) + 1e-9


def test_points_on_a_line_are_visited_end_to_end():
    rng = np.random.default_rng(7)
    x = rng.permutation(np.linspace(0.0, 90.0, 10))
    p = np.column_stack([x, 3.0 * x])
    assert np.isclose(path_length(p, short_path(p)), 90.0 * np.hypot(1.0, 3.0))


def test_the_paper_grid_of_nine_touches_in_a_serpentine():
    # 3 × 3 grid of pitch 30 mm: the shortest open path is a serpentine, 8 × 30 mm
    g = np.array([(x, y) for x in (0.0, 30.0, 60.0) for y in (0.0, 30.0, 60.0)])
    order = np.random.default_rng(3).permutation(9)
    assert np.isclose(path_length(g[order], short_path(g[order])), 240.0)


# 2-opt gives no guarantee: on this case a search found 1.17 of the shortest (one start)
_WORST = [[-69.217, -23.236], [-96.477, 89.272], [-3.203, -17.426]]
_WORST += [[13.183, -82.628], [4.556, 36.121], [94.97, 98.027]]


@settings(max_examples=40, deadline=None)
@example(np.array(_WORST))
@given(arrays(float, (6, 2), elements=st.floats(-100, 100, allow_nan=False)))
def test_six_points_close_to_the_shortest_path(p):
    best = min(path_length(p, o) for o in itertools.permutations(range(6)))
    assert path_length(p, short_path(p)) <= 1.3 * best + 1e-6


def test_hundreds_of_points_are_ordered_and_shortened():
    # the largest plans (500 touches): every point once, far shorter than a random order
    p = np.random.default_rng(11).uniform(-100.0, 100.0, (500, 2))
    order = short_path(p)
    assert sorted(order.tolist()) == list(range(500))
    assert path_length(p, order) < 0.1 * path_length(p)
