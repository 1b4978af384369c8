"""Who is within range of whom: a KD-tree neighbour search shared by the simulator and station.

Pure functions, positions in, edges out. The KD-tree (scipy's ``cKDTree``) makes the search
O(n log n + pairs) rather than all pairs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from cfswarm.spatial.edges import Edges, FloatArray


def neighbour_pairs(positions_m: FloatArray, range_m: float) -> np.ndarray:
    """(P, 2) index pairs i < j with ‖x_i − x_j‖ ≤ ``range_m``."""
    p = np.asarray(positions_m, dtype=np.float64)
    if len(p) < 2:
        return np.empty((0, 2), dtype=np.intp)
    return cKDTree(p).query_pairs(range_m, output_type="ndarray").astype(np.intp, copy=False)


def edges_within(positions_m: FloatArray, heading_rad: FloatArray, range_m: float,
                 pairs: np.ndarray | None = None) -> Edges:
    """Directed edges (both directions of each pair in range), as their owners see them.

    Coincident agents (distance 0) are left out: no bearing can be sensed between them.
    """
    p = np.asarray(positions_m, dtype=np.float64)
    if pairs is None:
        pairs = neighbour_pairs(p, range_m)
    i, j = pairs[:, 0], pairs[:, 1]
    delta = p[j] - p[i]
    d = np.hypot(delta[:, 0], delta[:, 1])
    keep = d > 0.0
    i, j, delta, d = i[keep], j[keep], delta[keep], d[keep]
    return Edges(owner=np.concatenate((i, j)), offset_m=np.concatenate((delta, -delta)),
                 distance_m=np.concatenate((d, d)),
                 heading_rad=np.concatenate((heading_rad[j], heading_rad[i])))
