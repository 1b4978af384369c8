"""The ground station (issue 4): from motion-capture frames to forwarded positions and views.

- :class:`PoseBridge`: each frame through the tracking check, the forwarder's mailbox, the local
  views at the control rate, and the listeners (recorder, fly loop);
- :class:`PositionForwarder` / :func:`forwarder_for_fleet`: each drone's own position to its
  estimator, unicast or packed broadcast as the radio plan says, on a thread of its own;
- :func:`build_local_views`: one :class:`~cfswarm.method.localview.LocalView` per tracked drone.
"""

from cfswarm.station.bridge import BridgeUpdate, DroneBridgeStats, PoseBridge
from cfswarm.station.forwarding import PositionForwarder, forwarder_for_fleet
from cfswarm.station.views import build_local_views

__all__ = [
    "BridgeUpdate",
    "DroneBridgeStats",
    "PoseBridge",
    "PositionForwarder",
    "build_local_views",
    "forwarder_for_fleet",
]
