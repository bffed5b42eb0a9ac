"""The probe-point CSV (docs/conventions.md), read and written strictly.

Header ``x,y,z`` (ball-centre machine coordinates at trigger, mm), optionally ``i,j,k``
(unit approach direction); one row a point; extra columns are ignored. Every problem is
an :class:`~mrfpos.errors.InputError` naming the file, the row or the column. The CSV
with its sidecar (the tip radius, plan and part) is the record
:class:`~mrfpos.probe.records.ProbeReading`, read by :func:`~mrfpos.probe.records.read_probe`;
the vision and localization JSON are read there too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._io import read_csv_numbers, write_text_atomic
from ..errors import InputError

__all__ = ["format_probe_csv", "read_probe_csv", "write_probe_csv"]

Array = NDArray[np.float64]


def read_probe_csv(path: str | Path) -> tuple[Array, Array | None]:
    """Read a probe CSV.

    Returns
    -------
    points : (n, 3) ndarray
        Ball centres, machine frame, mm.
    approach : (n, 3) ndarray or None
        Unit approach directions when the file has ``i,j,k`` (normalised).
    """
    data = read_csv_numbers(
        path,
        "probe",
        ("x", "y", "z"),
        optional=("i", "j", "k"),
        quantities=dict.fromkeys("xyzijk", "coordinate_mm"),
    )
    points = data[:, :3]
    approach = None
    if data.shape[1] == 6:
        approach = data[:, 3:]
        norm = np.linalg.norm(approach, axis=1)
        bad = np.flatnonzero(norm < 1e-9)
        if bad.size:
            raise InputError(f"{path}: row {bad[0] + 2}: approach vector i,j,k is zero")
        approach = approach / norm[:, None]
    return points, approach


def format_probe_csv(points: ArrayLike, approach: ArrayLike | None = None) -> str:
    """Probe points (and approach vectors) as the text of the contract's CSV."""
    P = np.asarray(points, dtype=float)
    lines = ["x,y,z" + (",i,j,k" if approach is not None else "")]
    A = None if approach is None else np.asarray(approach, dtype=float)
    for k in range(P.shape[0]):
        vals = list(P[k]) + ([] if A is None else list(A[k]))
        lines.append(",".join(f"{v:.9f}" for v in vals))
    return "\n".join(lines) + "\n"


def write_probe_csv(path: str | Path, points: ArrayLike, approach: ArrayLike | None = None) -> Path:
    """Write probe points (and approach vectors) as the contract's CSV, atomically."""
    return write_text_atomic(path, format_probe_csv(points, approach))
