"""The emulated vehicle behind the mock firmware: commander, localization, high-level commander,
supervisor, estimator, battery and dynamics of one Crazyflie (ports 3, 6, 7, 8, 9).

The firmware router calls :class:`Vehicle` (see :mod:`cfswarm.mock.contract`).
"""

from cfswarm.mock.vehicle.options import PROTOCOL_VERSION_CURRENT, VehicleOptions
from cfswarm.mock.vehicle.state import CommandRecord, VehicleState
from cfswarm.mock.vehicle.vehicle import Vehicle

__all__ = [
    "PROTOCOL_VERSION_CURRENT",
    "CommandRecord",
    "Vehicle",
    "VehicleOptions",
    "VehicleState",
]
