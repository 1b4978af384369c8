"""cfswarm: a Crazyflie swarm ground station flying Karagüzel's collective foraging method.

The public names below are the supported API; modules not re-exported here are internal.
"""

from cfswarm._version import __version__
from cfswarm.arena import Arena
from cfswarm.config import DroneConfig, FleetConfig, load_fleet
from cfswarm.errors import CfswarmError, ConfigError, FieldError, UsageError
from cfswarm.field import ScalarField, load_field
from cfswarm.method import (
    AgentController,
    FieldScale,
    LocalView,
    MethodParams,
    Setpoint,
    agent_step,
    preset,
    swarm_step,
)
from cfswarm.sim.simulator import ParticleSim, SimResult, SimSettings

__all__ = [
    "AgentController",
    "Arena",
    "CfswarmError",
    "ConfigError",
    "DroneConfig",
    "FieldError",
    "FieldScale",
    "FleetConfig",
    "LocalView",
    "MethodParams",
    "ParticleSim",
    "ScalarField",
    "Setpoint",
    "SimResult",
    "SimSettings",
    "UsageError",
    "__version__",
    "agent_step",
    "load_field",
    "load_fleet",
    "preset",
    "swarm_step",
]
