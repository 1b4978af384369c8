"""One drone's controller: the method from its local view alone.

:class:`AgentController` is what a per-drone controller process runs. It keeps the drone's virtual
heading and sees nothing but the :class:`~cfswarm.method.localview.LocalView` it is handed.
"""

from __future__ import annotations

import numpy as np

from cfswarm.method.core import step
from cfswarm.method.localview import LocalView, Setpoint
from cfswarm.method.modulation import FieldScale
from cfswarm.method.params import MethodParams
from cfswarm.spatial.edges import Edges, WallContacts


def _pair(v: np.ndarray) -> tuple[float, float]:
    return (float(v[0]), float(v[1]))


def agent_step(params: MethodParams, scale: FieldScale, view: LocalView) -> Setpoint:
    """The setpoint for one drone from its local view (the same arithmetic as the swarm step)."""
    offsets = view.neighbour_offsets_m
    # The same arithmetic as the swarm's edges (cfswarm.spatial.neighbours), not np.hypot: a
    # replay that recomputes a simulation's setpoints from its views must match bit for bit.
    dx, dy = offsets[:, 0], offsets[:, 1]
    distances = np.sqrt(dx * dx + dy * dy)
    seen = distances > 0.0
    edges = Edges(owner=np.zeros(int(seen.sum()), dtype=np.intp), offset_m=offsets[seen],
                  distance_m=distances[seen], heading_rad=view.neighbour_headings_rad[seen])
    walls = WallContacts(owner=np.zeros(len(view.wall_distances_m), dtype=np.intp),
                         distance_m=np.maximum(view.wall_distances_m, 1e-3),
                         normal=view.wall_normals)
    r = step(params, scale, np.array([view.own_value]), np.array([view.heading_rad]), edges, walls)
    return Setpoint(
        velocity_m_s=_pair(r.velocity_m_s[0]), heading_rad=float(r.heading_rad[0]),
        speed_m_s=float(r.speed_m_s[0]), turn_rate_rad_s=float(r.turn_rate_rad_s[0]),
        sigma_m=float(r.sigma_m[0]), proximal=_pair(r.proximal[0]),
        alignment=_pair(r.alignment[0]), boundary=_pair(r.boundary[0]),
        total=_pair(r.total[0]), own_value=view.own_value)


class AgentController:
    """The controller of one drone: holds its heading, turns local views into setpoints."""

    def __init__(self, params: MethodParams, scale: FieldScale, heading_rad: float) -> None:
        self.params = params
        self.scale = scale
        self.heading_rad = float(heading_rad)

    def step(self, view: LocalView) -> Setpoint:
        """Compute this step's setpoint; the view's heading must be this controller's own."""
        setpoint = agent_step(self.params, self.scale, view)
        self.heading_rad = setpoint.heading_rad
        return setpoint
