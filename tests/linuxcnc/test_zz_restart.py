"""A restarted controller (last in the session: the sim-machine's other tests share the one
LinuxCNC, and a restart re-creates it under them)."""

from __future__ import annotations

import numpy as np


def test_a_restart_forgets_g54_and_homes(sim):
    """G54 persists in LinuxCNC's .var file; the driver deletes it before every start, so a
    restarted (e.g. wedged) controller comes back homed with G54 zero."""
    out = sim.mdi("G10 L2 P1 X5 Y6 Z7 R8")
    assert np.allclose(out["status"]["g5x_offset"][:3], [5, 6, 7])
    sim.restart()
    status = sim.status()
    assert np.allclose(status["g5x_offset"][:3], 0.0) and status["rotation_xy"] == 0.0
    assert all(status["homed"]) and status["milltask_alive"]
