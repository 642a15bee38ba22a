"""A small curved grid mesh for the fabricated correspondence runs of these tests."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def grid():
    """``(points (120, 3) mm, triangles (198, 3))``: a 12 x 10 grid over a bump."""
    rows, cols = 12, 10
    u, v = np.meshgrid(np.linspace(-60, 60, cols), np.linspace(-80, 80, rows))
    points = np.stack([u.ravel(), v.ravel(), 20 * np.exp(-(u**2 + v**2).ravel() / 3000)], 1)
    tris = []
    for r in range(rows - 1):
        for c in range(cols - 1):
            a, b, d, e = r * cols + c, r * cols + c + 1, (r + 1) * cols + c, (r + 1) * cols + c + 1
            tris += [[a, b, e], [a, e, d]]
    return points, np.array(tris)
