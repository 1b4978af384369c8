"""The firmware emulator of one Crazyflie: CRTP in, CRTP out, transport-agnostic.

``Firmware(vehicle, options, clock, violations, radio_address)`` serves link (15), platform
(13), log (5), param (2) and mem (4) itself and hands ports 3, 6, 7, 8 and 9 to the vehicle.
"""

from __future__ import annotations

from cfswarm.mock.firmware.options import CURRENT_PROTOCOL_VERSION, FirmwareOptions
from cfswarm.mock.firmware.router import FIRMWARE_PORTS, Firmware, VehicleModel

__all__ = ["CURRENT_PROTOCOL_VERSION", "FIRMWARE_PORTS", "Firmware", "FirmwareOptions",
           "VehicleModel"]
