"""Human3.6M's world (millimetres, +z up) against tcjax's (metres, +y up, docs/conventions.md).

The release's world has the floor near z = 0 and +z up; tcjax's has +y up (the PVH's search box,
``rotate_about_vertical`` and every builder assume it). Readers turn points and cameras by the
proper rotation ``H36M_TO_WORLD`` (x stays, the release's +z becomes +y, its +y becomes −z) and
scale millimetres to metres; writers undo both. Distances and MPJPE are unchanged.
"""

from __future__ import annotations

import numpy as np

MM = 1e-3
"""Metres per millimetre (the release's unit)."""

H36M_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""``X_tcjax = H36M_TO_WORLD @ X_h36m``: a rotation (det +1), +z up → +y up."""


def points_to_world(points_mm_Nx3: np.ndarray) -> np.ndarray:
    """Release points (..., 3) mm, +z up → tcjax world (..., 3) float64 metres, +y up."""
    return np.asarray(points_mm_Nx3, np.float64) @ H36M_TO_WORLD.T * MM


def points_from_world(points_m_Nx3: np.ndarray) -> np.ndarray:
    """tcjax world (..., 3) metres → release points (..., 3) float64 mm (``points_to_world``⁻¹)."""
    return np.asarray(points_m_Nx3, np.float64) @ H36M_TO_WORLD / MM
