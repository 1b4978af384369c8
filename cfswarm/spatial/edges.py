"""The edge form of local views: one row per (agent, neighbour) pair and per (agent, wall) contact.

Planar, arena frame, metres and radians. Shared by the method, the simulator and the station.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class Edges:
    """Neighbour pairs as seen by their owner.

    ``owner[e]`` is the agent that sees edge ``e``; ``offset_m[e]`` the displacement from the owner
    to the neighbour (E, 2); ``distance_m[e]`` its length (E,), > 0; ``heading_rad[e]`` the
    neighbour's shared heading (E,).
    """

    owner: IntArray
    offset_m: FloatArray
    distance_m: FloatArray
    heading_rad: FloatArray


@dataclass(frozen=True)
class WallContacts:
    """Walls within range: ``owner`` (W,), ``distance_m`` (W,) > 0, inward ``normal`` (W, 2)."""

    owner: IntArray
    distance_m: FloatArray
    normal: FloatArray
