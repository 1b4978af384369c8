"""The ground station: from motion-capture poses to each drone's local view (issue 4).

So far: :func:`build_local_views` (section 4, "Local views"), a pure function from one frame of
poses and shared headings to one :class:`~cfswarm.method.localview.LocalView` per tracked drone.
"""

from cfswarm.station.views import build_local_views

__all__ = ["build_local_views"]
