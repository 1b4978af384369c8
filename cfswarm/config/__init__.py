"""The fleet file: strict loading of ``fleet.yaml`` into frozen, typed, merged objects.

    fleet = load_fleet("fleet.yaml")     # raises ConfigError listing every problem at once
    for drone in fleet.drones: ...       # DroneConfig, defaults already merged

The keys, types, defaults, units and ranges are documented in ``docs/config.md``.
"""

from cfswarm.config.controller import U_MAX_LIMIT_M_S
from cfswarm.config.fleet import (
    BatteryThresholds,
    DroneConfig,
    FieldSettings,
    FleetConfig,
    Geofence,
    MocapConfig,
    MocapOrigin,
    RadioConfig,
    RecordingConfig,
    SafetyConfig,
    SensingConfig,
    SimConfig,
    StationConfig,
)
from cfswarm.config.loader import load_fleet, parse_fleet

__all__ = [
    "U_MAX_LIMIT_M_S",
    "BatteryThresholds",
    "DroneConfig",
    "FieldSettings",
    "FleetConfig",
    "Geofence",
    "MocapConfig",
    "MocapOrigin",
    "RadioConfig",
    "RecordingConfig",
    "SafetyConfig",
    "SensingConfig",
    "SimConfig",
    "StationConfig",
    "load_fleet",
    "parse_fleet",
]
