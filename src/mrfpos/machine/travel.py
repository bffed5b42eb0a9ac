"""The order a measuring program visits its points in: a short open path.

The camera's shots and the probe's touches are measured in any order (the fits do not
depend on it), so the program visits them along a short path: from each of a few start
points (every point up to ``ALL_STARTS``; beyond, the first and the extremes in x and y) a
nearest-neighbour path, improved by 2-opt (reversing a stretch while that shortens it, the
gains of one stretch start computed at once), and the shortest of these. A plan's nine
touches or six shots take a millisecond; its largest, 500 touches, well under a second.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ALL_STARTS", "path_length", "short_path"]

#: Up to this many points every point is tried as the start.
ALL_STARTS = 16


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
    if n <= ALL_STARTS:
        starts = list(range(n))
    else:
        ends = [int(f(p[:, k])) for k in range(p.shape[1]) for f in (np.argmin, np.argmax)]
        starts = list(dict.fromkeys([0, *ends]))
    for start in starts:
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
        for i in range(n - 1):
            # reversing order[i:j+1] replaces the edges (i-1, i) and (j, j+1) by (i-1, j)
            # and (i, j+1); at the path's ends an edge that is not there costs nothing
            j = np.arange(i + 1, n)
            nxt = np.minimum(j + 1, n - 1)
            tail = np.where(j + 1 < n, 1.0, 0.0)
            oi, oj, on = order[i], order[j], order[nxt]
            if i == 0:
                gain = tail * (d[oj, on] - d[oi, on])
            else:
                a = order[i - 1]
                gain = d[a, oi] - d[a, oj] + tail * (d[oj, on] - d[oi, on])
            k = int(np.argmax(gain))
            if gain[k] > 1e-9:
                jj = int(j[k])
                order[i : jj + 1] = order[i : jj + 1][::-1].copy()
                improved = True
