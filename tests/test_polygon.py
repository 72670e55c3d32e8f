"""Polygon clipping shared by scene ingestion and pair selection."""

from __future__ import annotations

import numpy as np

from stockvol import polygon


def test_clip_polygon_cases():
    sq = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    tri = np.array([[1, -1], [3, 1], [1, 3]], float)[::-1]  # clockwise: orientation must not matter
    out = polygon.clip_polygon(sq, tri)
    assert abs(abs(polygon.signed_area(out)) - 2.0) < 1e-12
    assert len(polygon.clip_polygon(sq, sq + 5)) == 0
    inner = polygon.clip_polygon(sq, sq * 10 - 1)
    assert abs(polygon.signed_area(inner) - 4.0) < 1e-12
