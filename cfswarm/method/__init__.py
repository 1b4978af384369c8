"""The collective foraging method (docs/method.md): pure, vectorised, one implementation."""

from cfswarm.method.agent import AgentController, agent_step
from cfswarm.method.core import StepResult, step, wrap_angle
from cfswarm.method.localview import LocalView, Setpoint
from cfswarm.method.modulation import FieldScale, desired_sigma, speed_factor
from cfswarm.method.params import MODULATIONS, PRESETS, MethodParams, Modulation, preset
from cfswarm.method.swarm import swarm_step
from cfswarm.spatial.edges import Edges, WallContacts

__all__ = [
    "MODULATIONS",
    "PRESETS",
    "AgentController",
    "Edges",
    "FieldScale",
    "LocalView",
    "MethodParams",
    "Modulation",
    "Setpoint",
    "StepResult",
    "WallContacts",
    "agent_step",
    "desired_sigma",
    "preset",
    "speed_factor",
    "step",
    "swarm_step",
    "wrap_angle",
]
