"""cfswarm: a Crazyflie swarm ground station flying Karagüzel's collective foraging method."""

from cfswarm._version import __version__

__all__ = ["__version__"]
