"""A stylus calibration file with chosen radii (the tests of where a stylus is refused)."""

from __future__ import annotations

import json
from pathlib import Path


def stylus_file(path: Path, effective: float, nominal: float = 1.0) -> Path:
    """Write ``probe-calibrate fit``'s JSON for a ball of ``nominal`` mm qualified at
    ``effective`` mm (25 mm reference sphere, F25) to ``path``; returns it."""
    path.write_text(
        json.dumps(
            {
                "format": "mrfpos-stylus-1",
                "effective_radius_mm": effective,
                "radius_std_mm": 1e-4,
                "nominal_radius_mm": nominal,
                "feed_mm_min": 25.0,
                "repeatability_mm": 5e-4,
                "sphere_diameter_mm": 25.0,
            }
        )
    )
    return path
