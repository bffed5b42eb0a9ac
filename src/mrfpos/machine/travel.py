"""The order a measuring program visits its points in: a short open path.

The camera's shots and the probe's touches are measured in any order (the fits do not
depend on it), so the program visits them along a short path: for every start point a
nearest-neighbour path, improved by 2-opt (reversing a stretch while that shortens it), and
the shortest of these. A handful to a few dozen points: exact enough, and instant.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["path_length", "short_path"]


def path_length(points: ArrayLike, order: ArrayLike | None = None) -> float:
    """Length of the open path through ``points`` ((n, d), mm) in ``order``, mm."""
    p = np.asarray(points, dtype=float)
    if order is not None:
        p = p[np.asarray(order, dtype=int)]
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


def short_path(points: ArrayLike) -> NDArray[np.intp]:
    """An order of ``points`` ((n, d), mm) whose open path is short (module notes).

    Deterministic: ties are broken by the points' given order, so the same points give the
    same order. Returns the indices, a permutation of ``range(n)``.
    """
    p = np.asarray(points, dtype=float)
    n = len(p)
    if n <= 2:
        return np.arange(n)
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    best, best_len = np.arange(n), path_length(p)
    for start in range(n):
        order = _nearest_neighbour(d, start)
        _two_opt(order, d)
        length = float(d[order[:-1], order[1:]].sum())
        if length < best_len - 1e-9:
            best, best_len = order, length
    return best


def _nearest_neighbour(d: NDArray[np.float64], start: int) -> NDArray[np.intp]:
    n = len(d)
    seen = np.zeros(n, bool)
    order = [start]
    seen[start] = True
    for _ in range(n - 1):
        row = np.where(seen, np.inf, d[order[-1]])
        k = int(np.argmin(row))
        order.append(k)
        seen[k] = True
    return np.array(order, dtype=np.intp)


def _two_opt(order: NDArray[np.intp], d: NDArray[np.float64]) -> None:
    """Reverse order[i:j+1] while that shortens the open path (in place)."""
    n = len(order)
    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            for j in range(i + 1, n):
                a, b = order[i - 1], order[i]
                c = order[j]
                before = d[a, b] + (d[c, order[j + 1]] if j + 1 < n else 0.0)
                after = d[a, c] + (d[b, order[j + 1]] if j + 1 < n else 0.0)
                if after < before - 1e-9:
                    order[i : j + 1] = order[i : j + 1][::-1].copy()
                    improved = True
        # reversing the head (i = 0) of an open path: the first point may change too
        for j in range(1, n - 1):
            if d[order[0], order[j + 1]] < d[order[j], order[j + 1]] - 1e-9:
                order[: j + 1] = order[: j + 1][::-1].copy()
                improved = True
