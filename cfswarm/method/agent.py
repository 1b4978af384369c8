"""One drone's controller: the method from its local view alone.

:class:`AgentController` is what a per-drone controller process runs. It keeps the drone's virtual
heading and sees nothing but the :class:`~cfswarm.method.localview.LocalView` it is handed.
"""

from __future__ import annotations

from collections.abc import Sequence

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
    return agents_step(params, scale, (view,))[0]


def agents_step(params: MethodParams, scale: FieldScale,
                views: Sequence[LocalView]) -> list[Setpoint]:
    """The setpoint of each of several drones, each from its own local view alone.

    One vectorised :func:`~cfswarm.method.core.step` over the edges of every view, each edge
    owned by the drone whose view holds it: what drone i gets depends on ``views[i]`` only, and
    equals ``agent_step(params, scale, views[i])`` to the last bit (the same element-wise
    arithmetic, and sums taken per owner in the view's order). Costs about one ``agent_step``
    for a few dozen views, where a loop of them costs one each.
    """
    n = len(views)
    if n == 0:
        return []
    counts = np.fromiter((v.neighbour_count for v in views), dtype=np.intp, count=n)
    wall_counts = np.fromiter((len(v.wall_distances_m) for v in views), dtype=np.intp, count=n)
    offsets = (np.concatenate([v.neighbour_offsets_m for v in views]) if n > 1
               else views[0].neighbour_offsets_m)
    headings = (np.concatenate([v.neighbour_headings_rad for v in views]) if n > 1
                else views[0].neighbour_headings_rad)
    # The same arithmetic as the swarm's edges (cfswarm.spatial.neighbours), not np.hypot: a
    # replay that recomputes a simulation's setpoints from its views must match bit for bit.
    dx, dy = offsets[:, 0], offsets[:, 1]
    distances = np.sqrt(dx * dx + dy * dy)
    seen = distances > 0.0
    owner = np.repeat(np.arange(n, dtype=np.intp), counts)
    edges = Edges(owner=owner[seen], offset_m=offsets[seen], distance_m=distances[seen],
                  heading_rad=headings[seen])
    wall_distances = (np.concatenate([v.wall_distances_m for v in views]) if n > 1
                      else views[0].wall_distances_m)
    wall_normals = (np.concatenate([v.wall_normals for v in views]) if n > 1
                    else views[0].wall_normals)
    walls = WallContacts(owner=np.repeat(np.arange(n, dtype=np.intp), wall_counts),
                         distance_m=np.maximum(wall_distances, 1e-3), normal=wall_normals)
    own = np.fromiter((v.own_value for v in views), dtype=np.float64, count=n)
    heading = np.fromiter((v.heading_rad for v in views), dtype=np.float64, count=n)
    r = step(params, scale, own, heading, edges, walls)
    return [Setpoint(
        velocity_m_s=_pair(r.velocity_m_s[i]), heading_rad=float(r.heading_rad[i]),
        speed_m_s=float(r.speed_m_s[i]), turn_rate_rad_s=float(r.turn_rate_rad_s[i]),
        sigma_m=float(r.sigma_m[i]), proximal=_pair(r.proximal[i]),
        alignment=_pair(r.alignment[i]), boundary=_pair(r.boundary[i]),
        total=_pair(r.total[i]), own_value=views[i].own_value) for i in range(n)]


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
